"""`stemflex calibrate-friction`: the bar-and-crop friction measured against plots of known EI
(`daemon/replay/friction_calibration.py`, `daemon/replay/known_ei.py`).

The log: three lone wheat-like stems (l 600, h 450, s 20 mm; EI 45,000 / 50,000 / 55,000 N*mm^2;
heads 2.5 / 2.0 / 3.0 g, stems 1.0 / 0.8 / 1.2 g) drawn by the reference with a bar friction of 0.2
(`stemflex simulate`, 12 segments, bar steps of 8 mm: about a second each), played by the SOCEM
emulator on a pty into `stemflex run` (`reference_session.play`: lines of 0.01 in and 1 mN,
0.5 mN of noise, each plot started and ended on the control socket); the calibration reads the log
the live daemon wrote. C3's masses are declared at its plot start, the others' are given only in
KNOWN.csv.

Truths: the reference's own inputs (EI, masses, mu 0.2), never the calibration's output.
Tolerance on mu: a plot's mu_p is off the truth by (ln of its EI replayed at the true mu over the known
EI, plus the grid's interpolation error in ln EI there) over the slope -d ln EI / d mu (0.58 here,
measured from the grid's two points). Exact mode with loads reads EI within 0.13 % of direct runs
(docs/hifi.md) and the SOCEM's 1 mN print is 0.5 % of these 0.19-0.24 N peaks: 0.63 % of EI, 0.011 of
mu; the grid 0.1, 0.3 puts the truth halfway between its points, where the interpolation error is
largest, and that error is measured here against a replay at 0.2 (0.14 % of EI, 0.0025 of mu, is
asserted below 0.3 %): 0.015 in all, on the median. One plot can be off by more on its own (recorded
without noise, C1's flat top in 1 mN steps was read as several peaks, the first 1.4 % low: its mu_p
0.022 low); the median of the plots is what a calibration keeps for that reason. EI at the calibrated
value: the issue's 2 %, every plot.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import pytest
from reference_session import play
from replay_support import TracePlot
from stemflex.daemon.cli import main as cli_main
from stemflex.daemon.replay.friction_calibration import plot_mu
from stemflex.daemon.results.plots_csv import read_rows
from stemflex.drivers.emulators.trace import Trace

TRUE_MU = 0.2
GEOMETRY = {"length_mm": 600.0, "height_mm": 450.0, "spacing_mm": 20.0, "beams": 1}
PLOTS = {"C1": (45_000.0, 2.5, 1.0), "C2": (50_000.0, 2.0, 0.8), "C3": (55_000.0, 3.0, 1.2)}
DECLARED = {"C3"}  # masses at the plot start; the others' only in KNOWN.csv
GRID = "0.1,0.3"
MU_TOL = 0.015
NOISE_N = 0.0005  # the emulator's force noise (N): a quarter of the SOCEM's 1 mN print's step
EI_TOL = 0.02


@dataclass(frozen=True)
class Recorded:
    files: list[Path]  # the logs the live daemon wrote


def _cli(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli_main(list(args))
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    folder = tmp_path_factory.mktemp("calibration")
    plots = []
    for pid, (ei, head, stem) in PLOTS.items():
        csv = folder / f"{pid}.csv"
        rc, _, err = _cli("simulate", "--length", "600", "--height", "450", "--spacing", "20", "--beams", "1",
                          "--ei", str(ei), "--head-mass-g", str(head), "--stem-mass-g", str(stem),
                          "--bar-friction", str(TRUE_MU), "--segments", "12", "--step", "8",
                          "-o", str(csv))  # fmt: skip
        assert rc == 0, err
        loads = {"head_mass_g": head, "stem_mass_g": stem} if pid in DECLARED else {}
        plots.append(TracePlot(pid, Trace.from_csv(csv), {**GEOMETRY, **loads}))
    (folder / "live").mkdir()
    live = play(folder / "live", plots, "", noise_n=NOISE_N, seed=11)
    assert set(live.rows) == set(PLOTS), live.rows  # every plot recorded and ended live
    return Recorded([live.mcap])


def _known(path: Path, rows: dict[str, float] | None = None) -> Path:
    """KNOWN.csv: each plot's known EI (default: the reference's) and its masses, except the declared."""
    lines = ["plot_id,ei_n_mm2,head_mass_g,stem_mass_g"]
    for pid, (ei, head, stem) in PLOTS.items():
        masses = ("", "") if pid in DECLARED else (f"{head:g}", f"{stem:g}")
        lines.append(",".join((pid, f"{(rows or {}).get(pid, ei):g}", *masses)))
    path.write_text("\n".join(lines) + "\n")
    return path


def _calibrate(session: Recorded, known: Path, *extra: str) -> tuple[int, str, str]:
    return _cli("calibrate-friction", *map(str, session.files), "--known", str(known), "--grid", GRID,
                "--jobs", "1", *extra)  # fmt: skip


def _replayed_at(session: Recorded, mu: float, out: Path) -> dict[str, float]:
    """Each plot's EI from a plain `stemflex replay` at ``mu`` with the true masses (N*mm^2)."""
    masses = [f"--override={pid}:{k}={v:g}" for pid, (_, head, stem) in PLOTS.items()
              for k, v in (("head_mass_g", head), ("stem_mass_g", stem))]  # fmt: skip
    rc, _, err = _cli("replay", *map(str, session.files), "-o", str(out), "--jobs", "1", "--no-progress",
                      "--set", "solver.model=hifi", "--set", "solver.estimator=peaks",
                      f"--override=bar_friction={mu:g}", *masses)  # fmt: skip
    assert rc == 0, err
    return {r["plot_id"]: float(r["ei_n_mm2"]) for r in read_rows(out)}


def test_the_calibration_finds_the_friction_the_reference_drew(session: Recorded, tmp_path: Path) -> None:
    rc, out, err = _calibrate(session, _known(tmp_path / "known.csv"), "--json")
    assert rc == 0, err
    got = json.loads(out)
    assert got["grid"] == [0.1, 0.3] and got["n"] == 3
    by = {p["plot_id"]: p for p in got["plots"]}
    for pid, (ei, head, stem) in PLOTS.items():  # the masses used: KNOWN.csv's, or the plot start's for C3
        assert float(by[pid]["head_mass_g"]) == head and float(by[pid]["stem_mass_g"]) == stem
        e_low, e_high = by[pid]["ei_n_mm2"]
        assert e_low > ei > e_high  # friction raises the force: declaring more of it lowers EI
    mu = got["bar_friction"]
    assert abs(mu - TRUE_MU) <= MU_TOL, got
    assert got["setting"] == f"plots.bar_friction = {mu:.2f}" and got["bar_friction_kept"] == round(mu, 2)
    mus = sorted(p["bar_friction"] for p in got["plots"])
    assert mu == pytest.approx(mus[1], abs=1e-12)  # the median of three
    assert got["iqr"] == pytest.approx((mus[2] - mus[1]) / 2 + (mus[1] - mus[0]) / 2, abs=1e-12)

    # the tolerance's ingredients, measured: the grid's interpolation error at the true mu against a
    # replay there, and each plot's mu_p where its EI at the true mu puts it
    at_truth = _replayed_at(session, TRUE_MU, tmp_path / "truth.csv")
    for pid, p in by.items():
        e_low, e_high = p["ei_n_mm2"]
        slope = math.log(e_low / e_high) / 0.2  # -d ln EI / d mu
        assert 0.4 < slope < 0.8, slope  # the peaks' +8 / +15 / +22 % at 0.1 / 0.2 / 0.3: about 0.66
        interp = math.sqrt(e_low * e_high) / at_truth[pid] - 1.0  # halfway in ln EI
        assert abs(interp) < 0.003, (pid, interp)
        expected = TRUE_MU + (math.log(at_truth[pid] / PLOTS[pid][0]) + math.log1p(interp)) / slope
        assert p["bar_friction"] == pytest.approx(expected, abs=1e-4), pid  # EI's 0.1 N*mm^2 decimals
    # EI replayed at the value kept: within 2 % of the known EI, every plot
    kept = got["bar_friction_kept"]
    at_kept = at_truth if kept == TRUE_MU else _replayed_at(session, kept, tmp_path / "kept.csv")
    errors = {pid: at_kept[pid] / PLOTS[pid][0] - 1.0 for pid in PLOTS}
    assert all(abs(e) <= EI_TOL for e in errors.values()), errors

    rc, text, err = _calibrate(session, tmp_path / "known.csv")  # the text report (its ratios kept)
    assert rc == 0, err
    assert f"keep it: plots.bar_friction = {kept:.2f}" in text and "under [plots]" in text
    assert f"mu {mu:.3f} (median of 3 plots; IQR {got['iqr']:.3f}" in text
    print(f"mu {mu:.4f} (error {mu - TRUE_MU:+.4f}), per plot "
          + ", ".join(f"{pid} {p['bar_friction']:.4f}" for pid, p in by.items())
          + f"; kept {kept}: EI " + ", ".join(f"{e:+.2%}" for e in errors.values())
          + f"; calibration {got['seconds']:.1f} s")  # fmt: skip


def test_a_known_ei_outside_the_grid_is_reported_not_clipped(session: Recorded, tmp_path: Path) -> None:
    # C2 far stiffer than any mu of the grid reads it, C3 far softer: neither is clipped to the grid's end
    known = _known(tmp_path / "known.csv", {"C2": 50_000.0 * 1.2, "C3": 55_000.0 * 0.8})
    rc, out, err = _calibrate(session, known, "--json")
    assert rc == 0, err
    got = json.loads(out)
    by = {p["plot_id"]: p for p in got["plots"]}
    assert by["C2"]["bar_friction"] is None and by["C2"]["why"].startswith("mu below 0.1: the known EI 60000")
    assert by["C3"]["bar_friction"] is None and by["C3"]["why"].startswith("mu above 0.3: the known EI 44000")
    assert got["n"] == 1 and got["bar_friction"] == by["C1"]["bar_friction"]
    rc, text, _ = _calibrate(session, known)
    assert rc == 0 and "mu below 0.1" in text and "mu above 0.3" in text
    # no plot inside: nothing to keep, a nonzero status
    rc, text, err = _calibrate(session, _known(tmp_path / "none.csv", {p: 1e6 for p in PLOTS}))
    assert rc == 1 and "nothing to keep" in err and "plots.bar_friction =" not in text


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("plot_id,ei\nC1,45000\n", ":1: column 'ei' is not one of plot_id, ei_n_mm2"),
        ("plot_id,head_mass_g\nC1,2\n", ":1: no ei_n_mm2 column"),
        ("plot_id,ei_n_mm2\nC1,45000\nC2,0\n", ":3 column ei_n_mm2: ei_n_mm2=0 is out of bounds: 0 < ei"),
        ("plot_id,ei_n_mm2\nC1,-5\n", ":2 column ei_n_mm2: ei_n_mm2=-5 is out of bounds"),
        ("plot_id,ei_n_mm2\nC1,lots\n", ":2 column ei_n_mm2: not a number: 'lots'"),
        ("plot_id,ei_n_mm2\nC1,45000\nC1,46000\n", ":3: plot_id 'C1' appears twice (first on line 2)"),
        ("plot_id,ei_n_mm2,head_mass_g\nC1,45000,-1\n", ":2 column head_mass_g: must be within 0..100 g"),
        ("plot_id,ei_n_mm2\nC1,45000,3\n", ":2: 3 cells but the header has 2 columns"),
        ("plot_id,ei_n_mm2\nC1,4e4\nX9,1e3\nY7,2e3\n", ": plots not in the logs: X9 (line 3), Y7 (line 4) ("),
        ("plot_id,ei_n_mm2\n", ": no plot in it"),
    ],
)
def test_a_bad_known_csv_is_refused_naming_file_line_and_field(
    session: Recorded, tmp_path: Path, text: str, words: str
) -> None:
    known = tmp_path / "known.csv"
    known.write_text(text)
    rc, out, err = _calibrate(session, known)
    assert rc == 2 and out == ""
    assert err.startswith(f"stemflex calibrate-friction: error: {known}") and words in err, err
    assert "Traceback" not in err and "replayed at mu" not in err  # refused before any replay


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("--override", "bar_friction=0.1"), "--override bar_friction: the calibration sets it"),
        (("--set", "plots.bar_friction=0.1"), "--set plots.bar_friction: the calibration sets it"),
        (("--set", "solver.model=prbm"), "--set solver.model: the calibration sets it"),
        (("--override", "Z1:head_mass_g=2"), "--override for plots not in the logs: Z1"),
        (("--grid", "0.3,0.1"), "the grid must rise strictly: 0.3, 0.1"),
        (("--grid", "0.1"), "the grid needs at least 2 values of mu, got 1"),
        (("--grid", "0.1,3"), "grid value 3 is outside 0..2"),
        (("--grid", "0.1,x"), "expected numbers separated by commas"),
    ],
)
def test_what_the_calibration_sets_itself_is_refused(
    session: Recorded, tmp_path: Path, args: tuple[str, ...], words: str
) -> None:
    known = _known(tmp_path / "known.csv")
    files = map(str, session.files)
    rc, _, err = _cli("calibrate-friction", *files, "--known", str(known), "--jobs", "1", *args)
    assert rc == 2 and words in err and "Traceback" not in err, err


def test_mu_is_interpolated_in_ln_ei_between_the_bracketing_points() -> None:
    grid = (0.0, 0.1, 0.2, 0.3)
    ei = [40_000.0 * math.exp(-0.66 * m) for m in grid]  # ln EI linear in mu: interpolation exact
    for mu in (0.0, 0.04, 0.1, 0.173, 0.3):
        got, why = plot_mu(grid, ei, 40_000.0 * math.exp(-0.66 * mu))
        assert why == "" and got == pytest.approx(mu, abs=1e-12)
    got, _ = plot_mu((0.0, 0.2), [50_000.0, 40_000.0], 45_000.0)  # halfway in ln EI, not in EI
    assert got == pytest.approx(0.2 * math.log(50 / 45) / math.log(50 / 40), abs=1e-12)
    assert plot_mu(grid, [ei[0], None, ei[2], ei[3]], ei[1])[0] == pytest.approx(0.1, abs=1e-12)
    assert plot_mu(grid, [None] * 4, 1.0) == (None, "no EI at any mu of the grid")
    assert plot_mu(grid, [None, ei[1], None, None], 1.0)[1] == "EI at mu 0.1 only (none at mu 0, 0.2, 0.3)"
    assert "does not fall as mu rises" in plot_mu(grid, [ei[0], ei[2], ei[1], ei[3]], ei[1])[1]
    assert plot_mu(grid, ei, ei[0] * 1.01)[1].startswith("mu below 0:")
    assert plot_mu(grid, ei, ei[3] * 0.99)[1].startswith("mu above 0.3:")
