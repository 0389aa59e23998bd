"""A wheat stem's rounded maximum read out of a noisy trace: unbiased, in the reader and live.

The reference (`stemflex simulate`: 3 stems, l 800 mm, h 600 mm, s 15 mm, EI 40,000 N*mm^2, heads
2.5 g, stems 1 g, bar friction 0.15; 10 segments) draws a wheat row whose first stem peaks 150 mm
of travel before it slips, at 0.254 N. The load cell's noise of the wheat field, 0.02 N, is 8 % of
that peak. The independent truth is the reference's own first maximum (`fx_peaks`).

Shown: over 40 draws of the noise (the emulators' own sample generator: 1000 samples/s at 200 mm/s)
the reader's first maximum is unbiased to 0.5 % of the peak and within 2.5 % at its 90th
percentile, where a cap of a quarter spacing (the clean trace's rule) reads high by more than a
noise level's worth (+4 % here; +2.3 % median, up to +18 %, over the 200 recorded plots of the
wheat field, docs/field.md). Through the live daemon (the SOCEM emulator on a pty into `stemflex
run`, masses and friction declared at the plot start, exact mode) two noise draws of the row read
their first maximum within 2 % of the reference's and EI within 2 % of the drawn EI (the issue's
target with masses and friction declared). The row's later slips are steps of 0.06-0.07 N, about
2.5 times the reader's threshold at this noise: some are found, some not, and a plot short of them
is flagged slips_hidden (exact mode's steps say which the noise hides), not too_few_peaks; the same
trace started as 6 stems is flagged (at this noise the count cannot be checked: slips_hidden asks
for t to be checked; a wrong t reads EI 42 % low).
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
from reference_session import play
from replay_support import TracePlot
from stemflex.config.processing import PeakSettings
from stemflex.daemon.cli import main as cli_main
from stemflex.daemon.pipeline import stem_cycles
from stemflex.drivers.emulators.player import Player, PlayerConfig
from stemflex.drivers.emulators.trace import PlotRun, Trace

EI = 40_000.0
ROW = {"length_mm": 800.0, "height_mm": 600.0, "spacing_mm": 15.0, "beams": 3}
LOADS = {"head_mass_g": 2.5, "stem_mass_g": 1.0, "bar_friction": 0.15}
NOISE_N = 0.02  # the wheat field's load cell (docs/field.md)
DRAWS = 40


@pytest.fixture(scope="module")
def wheat_row(tmp_path_factory: pytest.TempPathFactory) -> tuple[Trace, float]:
    """The reference's trace of the row and its first stem's maximum (N)."""
    out = tmp_path_factory.mktemp("wheat") / "sim.csv"
    args = ["simulate", "--length", "800", "--height", "600", "--spacing", "15", "--beams", "3",
            "--ei", str(EI), "--head-mass-g", "2.5", "--stem-mass-g", "1", "--bar-friction", "0.15",
            "--segments", "10", "--step", "8", "--json", "-o", str(out)]  # fmt: skip
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        assert cli_main(args) == 0
    sim = json.loads(text.getvalue())
    assert sim["slip_x_mm"][0] - sim["fx_peak_x_mm"][0] > 100.0  # a rounded maximum, well before its slip
    return Trace.from_csv(out), float(sim["fx_peaks"][0])


def _sampled(trace: Trace, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x mm, Fx N, t s) of one pass, as the emulators generate them (their noise, their time base)."""
    config = PlayerConfig(rate_hz=1000.0, speed_mm_s=200.0, noise_n=NOISE_N, seed=seed)
    player = Player([PlotRun(trace, 0.5)], config, ())
    n = int((0.5 + trace.length_mm / 200.0 + 0.3) * 1000.0)
    block = player.block(n)
    return block.position_mm, block.force_n, block.t_s


def _first_maximum(x: np.ndarray, fx: np.ndarray, t: np.ndarray) -> float:
    cycles = stem_cycles.find_stem_cycles(x, fx, t, ROW["spacing_mm"], PeakSettings())
    if len(cycles):
        return float(cycles.max_fx_n[0])
    return stem_cycles.trace_maximum(x, fx, ROW["spacing_mm"], PeakSettings())


def test_a_rounded_maximum_is_read_without_the_noise_bias(
    wheat_row: tuple[Trace, float], monkeypatch: pytest.MonkeyPatch
) -> None:
    trace, truth = wheat_row
    draws = [_sampled(trace, seed) for seed in range(1, DRAWS + 1)]
    read = np.array([_first_maximum(*d) for d in draws]) / truth - 1.0
    assert np.all(np.isfinite(read))
    # the mean of 40 draws: its standard error is below 0.2 % where each draw is within a few percent
    assert abs(float(np.mean(read))) < 0.005, read
    assert float(np.percentile(np.abs(read), 90)) < 0.025, read
    # the draws are noisy enough to matter: the clean trace's cap (a quarter spacing each side of the
    # largest smoothed sample) reads high by more than 2 % of the peak on the same samples
    monkeypatch.setattr(stem_cycles, "_cap_reach_mm", lambda window_mm, cycle_mm, noisy: window_mm)
    narrow = np.array([_first_maximum(*d) for d in draws]) / truth - 1.0
    assert float(np.mean(narrow)) > 0.02, narrow
    print(f"first maximum over {DRAWS} draws at {NOISE_N} N: mean {np.mean(read):+.2%}, p90 "
          f"|{np.percentile(np.abs(read), 90):.2%}|; the quarter-spacing cap {np.mean(narrow):+.2%}")


def test_the_live_daemon_reads_a_noisy_wheat_row_within_two_percent(
    wheat_row: tuple[Trace, float], tmp_path: Path
) -> None:
    """Three noise draws of the row; a plot whose stems did not read as the model's pattern is
    flagged so (a slip of the noise in the first stem's long rise, about 1 draw in 200 in
    process), and the others read within 2 %."""
    trace, truth = wheat_row
    settings = "[plots]\nidle_end_s = 0\n[solver]\nmodel = \"hifi\"\nestimator = \"peaks\"\n"
    plots = [TracePlot(f"N{k}", trace, {**ROW, **LOADS}) for k in (1, 2, 3)]
    typo = TracePlot("T6", trace, {**ROW, **LOADS, "beams": 6})  # 6 typed for the row's 3 stems
    session = play(tmp_path, [*plots, typo], settings, noise_n=NOISE_N, seed=11)
    read = [session.rows[p.plot_id] for p in plots]
    # a stem count typed wrong is not passed as a good plot: at this noise the count cannot be
    # checked against the trace, and the flag says so (slips_hidden: check t), or the count differs
    wrong = set(session.rows["T6"]["flags"].split(";"))
    assert wrong & {"slips_hidden", "peak_count_mismatch", "too_few_peaks", "peak_pattern_mismatch"}, wrong
    plain = [r for r in read if "peak_pattern_mismatch" not in r["flags"].split(";")]
    assert len(plain) >= 2, read
    for row in plain:
        assert abs(float(row["fx_peak_n"]) / truth - 1.0) <= 0.02, row
        assert abs(float(row["ei_n_mm2"]) / EI - 1.0) <= 0.02, row
    for row in read:
        print(f"{row['plot_id']}: first maximum {float(row['fx_peak_n']) / truth - 1:+.2%}, "
              f"EI {float(row['ei_n_mm2']) / EI - 1:+.2%} ({row['flags']})")
