"""The stem reader on the reference model's traces, through the live path (SOCEM emulator + daemon).

The 18 geometries of the reference table (8 stems, l = 180 mm, EI = 63,000 N*mm^2; h/l 0.60 ... 0.878
x s = 10.4, 23.1, 40.0 mm; tests/data/reference_traces.npz) are played by the SOCEM emulator at
200 mm/s and 1000 lines/s (a sample every 0.2 mm) with 0.02 N noise into `stemflex run` (solver.model
= "hifi", plots started with their l, h, s and t = 8 through the control CLI). The log the daemon
wrote is then replayed (`stemflex replay`'s code) with other settings, so every column below comes
from the same recorded samples:

- `live (default)`: the live rows (the default: the whole-trace fit in exact mode, t from the plan);
- `cycles, first m`: the stem reader (the default reader), exact mode fed the first m maxima;
- `drops, first m`: the closed-form reader (peaks.reader = "drops"), the same: the baseline;
- `prbm release` / `prbm max`: the closed form fed the first m release forces / maxima;
- `auto, first m`: solver.model = "auto" (exact mode inside its table, the PRBM outside);
- `trace`: solver.estimator = "trace" with exact mode, when stemflex.solver.trace_fit exists.
The first-m columns set solver.estimator = "peaks" (the default, auto, fits the whole trace).

Also the reader alone (no daemon: the samples the daemon's plot holds, drawn offline at many phases
of the sample grid) against the reference's own slips and EI, at noise of 0.02 N and of 0.5 ... 5 %
of the first peak: stems found and made up, EI of the default (the whole-trace fit, t from the plan)
and of the first m maxima (this reader and the closed-form one), and why a plot has no EI. With
``--limit`` the detection limit: slips found against their jump over the sd of the reader's step;
with ``--unknown-t`` the whole-trace fit of plots whose plan gives no t.

Usage: .venv/bin/python benchmarks/bench_trace_reader.py [--seed 7] [--no-live] [--phases 10]
       [--limit] [--unknown-t]
"""

from __future__ import annotations

import argparse
import importlib.util
import itertools
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import reference_traces
from reference_session import play, started
from stemflex.config.processing import PeakSettings, ProcessingSettings, SolverSettings
from stemflex.daemon.pipeline.plot_result import compute_plot_result
from stemflex.daemon.pipeline.tracker import FinishedPlot, PlotGeometry
from stemflex.daemon.replay.reprocess import SettingsChange, replay_recording

SETTINGS = '[plots]\nidle_end_s = 0\n[solver]\nmodel = "hifi"\n'
NOISE_N = 0.02
NOISE_FRACTIONS = (0.005, 0.01, 0.02, 0.03, 0.05)  # noise sd as a fraction of the first peak


def _ei_error(row: dict[str, str], truth: float) -> str:
    v = row.get("ei_n_mm2", "")
    return f"{100 * (float(v) / truth - 1):+7.2f}" if v else "  no EI"


def _stems(row: dict[str, str]) -> int:
    cells = row.get("fx_peaks_n", "")
    return len(cells.split(";")) if cells else 0


def live_table(seed: int) -> None:
    plots = [reference_traces.load(n) for n in reference_traces.names()]
    peaks = "solver.estimator=peaks"  # the readers compared on their first m (the default fits the trace)
    variants = {
        "cycles, first m": (peaks,),
        "drops, first m": ("peaks.reader=drops", peaks),
        "prbm release": ("solver.model=prbm", peaks),
        "prbm max": ("solver.model=prbm", "solver.peak_value=max", peaks),
        "auto, first m": ("solver.model=auto", peaks),
    }
    if importlib.util.find_spec("stemflex.solver.trace_fit") is not None:
        variants["trace"] = ("solver.estimator=trace",)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        session = play(Path(tmp), [started(p) for p in plots], SETTINGS, noise_n=NOISE_N, seed=seed)
        took = time.perf_counter() - t0
        replays = {}
        for name, sets in variants.items():
            result = replay_recording([session.mcap], SettingsChange(sets=sets))
            replays[name] = {r["plot_id"]: r for r in result.rows}
    print(f"live: {len(plots)} plots through the daemon in {took:.0f} s (seed {seed}, noise {NOISE_N} N)")
    names = ["live (default)", *variants]
    print("EI error % (stems found of 8):")
    print("| h/l | s mm | folds | " + " | ".join(names) + " |")
    print("|---|---|---|" + "---|" * len(names))
    worst = 0.0
    missing = 0
    for p in plots:
        live = session.rows[p.name]
        cells = [f"{_ei_error(live, p.ei_n_mm2)} ({_stems(live)})"]
        for name in variants:
            row = replays[name][p.name]
            cells.append(f"{_ei_error(row, p.ei_n_mm2)} ({_stems(row)})")
        if live.get("ei_n_mm2"):
            worst = max(worst, abs(float(live["ei_n_mm2"]) / p.ei_n_mm2 - 1))
        else:
            missing += 1
        folds = int(np.sum(p.fold))
        print(
            f"| {p.height_mm / p.length_mm:.3f} | {p.spacing_mm:.1f} | {folds} | " + " | ".join(cells) + " |"
        )
    print(
        f"live rows (the default): max |EI error| {100 * worst:.2f} %, plots without EI: {missing}"
        " (target < 1 %, 0)"
    )


def _live_like_plot(p: reference_traces.ReferenceTrace, noise_n: float, seed: int) -> FinishedPlot:
    """The plot the daemon holds when the SOCEM plays p (tests/reference_traces.py's `played`)."""
    x, fx, t = p.played(noise_n, seed, speed_mm_s=200.0 if seed % 2 else 400.0)
    g = PlotGeometry(p.length_mm, p.height_mm, p.spacing_mm, p.stems)
    return FinishedPlot(p.name, g, {}, 0, 0, 1, 1, "ended", t, fx, t, x)


def _slips_found(p: reference_traces.ReferenceTrace, c: object) -> tuple[np.ndarray, int]:
    """Per reference slip: a stem's release within 0.2 spacings of it; and the stems made up (none near)."""
    got = np.asarray(getattr(c, "release_x_mm", np.empty(0)))
    slip_mm = p.slip_x_mm - p.x_mm[0]
    if not got.size:
        return np.zeros(p.stems, dtype=bool), 0
    d = np.abs(got[:, None] - slip_mm[None, :]) <= 0.2 * p.spacing_mm
    return d.any(axis=0), int(np.sum(~d.any(axis=1)))


def _noise_levels() -> list[tuple[str, object]]:
    return [("0.02 N", lambda p: NOISE_N)] + [
        (f"{100 * f:g} %", lambda p, f=f: f * float(p.peak_fx_n[0])) for f in NOISE_FRACTIONS
    ]


def reader_table(seeds: int) -> None:
    """The reader alone (compute_plot_result, exact mode, no daemon) on the samples the daemon's plot
    holds (SOCEM at 200 or 400 mm/s and 1000 lines/s, 0.01 in, 1 mN, the bar standing before and
    after), at phases of the sample grid set by the seed: stems found against the reference's slips,
    EI against the reference's: the default (solver.estimator = auto: the whole-trace fit, t from the
    plan) and the first m maxima (estimator = peaks) of this reader and of the closed-form reader
    (drops), the baseline in the same run."""
    print(
        f"\nreader alone, samples as the live plot holds them, {seeds} phases per geometry"
        " (18 geometries), exact mode; noise sd as % of the first peak. Stems: plots with all 8 (each"
        " slip within 0.2 s of the reference's), slips found of all, stems made up (none near a slip);"
        " EI: plots without EI, |EI error| median / max %"
    )
    print(
        "| noise | all 8 stems | slips found | made up | default: no EI | median | max"
        " | first m maxima: no EI | median | max | drops, first m maxima: all 8 | no EI | median | max |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    default = ProcessingSettings(solver=SolverSettings(model="hifi"))
    first_m = ProcessingSettings(solver=SolverSettings(model="hifi", estimator="peaks"))
    drops = ProcessingSettings(
        solver=SolverSettings(model="hifi", estimator="peaks"), peaks=PeakSettings(reader="drops")
    )
    traces = [reference_traces.load(n) for n in reference_traces.names()]
    n = len(traces) * seeds
    why: dict[str, dict[str, int]] = {}
    for label, noise_of in _noise_levels():
        complete, hits, made_up, errors = {"c": 0, "d": 0}, 0, 0, {"a": [], "p": [], "d": []}
        no_ei = {"a": 0, "p": 0, "d": 0}
        for p in traces:
            for seed in range(seeds):
                plot = _live_like_plot(p, noise_of(p), seed)
                for key, settings in (("a", default), ("p", first_m), ("d", drops)):
                    r = compute_plot_result(plot, settings)
                    if key != "p":
                        found, extra = _slips_found(p, r.peaks)
                        c = "c" if key == "a" else "d"
                        complete[c] += bool(found.all() and len(r.peaks) == p.stems)
                        if key == "a":
                            hits, made_up = hits + int(found.sum()), made_up + extra
                    if r.ei_n_mm2 is None or not np.isfinite(r.ei_n_mm2):
                        no_ei[key] += 1
                        reason = r.error or f"{len(r.peaks) if r.peaks is not None else 0} stems found"
                        tally = why.setdefault(f"{label}, {key}", {})
                        tally[reason] = tally.get(reason, 0) + 1
                    else:
                        errors[key].append(abs(r.ei_n_mm2 / p.ei_n_mm2 - 1))
        cells = [f"{complete['c']}/{n}", f"{hits}/{n * traces[0].stems}", str(made_up)]
        for key in ("a", "p", "d"):
            e = 100 * np.array(errors[key]) if errors[key] else np.array([np.nan])
            cells += ([f"{complete['d']}/{n}"] if key == "d" else []) + [
                str(no_ei[key]),
                f"{np.median(e):.2f}",
                f"{np.max(e):.2f}",
            ]
        print(f"| {label} | " + " | ".join(cells) + " |", flush=True)
    names = {"a": "default", "p": "first m maxima", "d": "drops"}
    for where, tally in why.items():
        label, key = where.split(", ")
        print(f"no EI at {label}, {names[key]}: " + "; ".join(f"{k} ({v})" for k, v in tally.items()))


def limit_table(seeds: int) -> None:
    """Slips found against their jump D over the standard deviation sigma_D of the reader's step
    statistic (two lines of w samples, w as the reader chose it for the trace): the detection limit.
    The last slip of each row is left out (the bar stops at the end of its travel there)."""
    from stemflex.daemon.pipeline.peaks import estimate_noise
    from stemflex.daemon.pipeline.stem_cycles import (
        NOISY_STEP,
        STEP_FRACTION,
        STEP_SAMPLES,
        find_stem_cycles,
        noise_weight,
        step_samples,
    )

    bins = [0, 2, 4, 6, 8, 10, 12, 15, 20, np.inf]
    rows: list[tuple[float, bool, bool]] = []
    below: dict[tuple[str, float, float], int] = {}  # slips under 10 sigma_D (20 at a fold)
    for name in reference_traces.names():
        p = reference_traces.load(name)
        jumps = p.slip_jumps_n()
        for f in (0.005, 0.01, 0.02, 0.03, 0.05):
            for seed in range(seeds):
                x, fx, t = p.played(f * float(p.peak_fx_n[0]), seed, 200.0 if seed % 2 else 400.0)
                c = find_stem_cycles(x, fx, t, p.spacing_mm, PeakSettings())
                noise = estimate_noise(fx)
                weight = noise_weight(noise, float(np.max(fx)))
                fraction = STEP_FRACTION + weight * (NOISY_STEP[0] - STEP_FRACTION)
                w = step_samples(
                    x,
                    p.spacing_mm,
                    fraction,
                    round(STEP_SAMPLES[1] + weight * (NOISY_STEP[1] - STEP_SAMPLES[1])),
                )
                sigma_d = noise * np.sqrt(2.0 * (4 * w + 2) / (w * (w + 1)))
                found, _ = _slips_found(p, c)
                rows += [(jumps[k] / sigma_d, bool(found[k]), bool(p.fold[k])) for k in range(p.stems - 1)]
                z = (jumps / sigma_d)[:-1]
                below[(name, f, 200.0 if seed % 2 else 400.0)] = int(
                    np.sum(z < np.where(p.fold[:-1], 20.0, 10.0))
                )
    z = np.array([r[0] for r in rows])
    hit = np.array([r[1] for r in rows])
    fold = np.array([r[2] for r in rows])
    print(
        f"\ndetection limit: slips found by |D| / sigma_D ({seeds} phases x noise 0.5, 1, 2, 3, 5 %"
        " x 18 geometries)"
    )
    print("| D / sigma_D | slips (no fold) | found | slips at folds | found |")
    print("|---|---|---|---|---|")
    for lo, hi in itertools.pairwise(bins):
        a, b = (z >= lo) & (z < hi) & ~fold, (z >= lo) & (z < hi) & fold
        ra = f"{100 * hit[a].mean():.1f} %" if a.any() else "-"
        rb = f"{100 * hit[b].mean():.1f} %" if b.any() else "-"
        print(f"| {lo:g} ... {hi:g} | {a.sum()} | {ra} | {b.sum()} | {rb} |")
    print(
        "\nslips (of the 7 before the row's end) under the limit (10 sigma_D, 20 at a fold),"
        " at 200 / 400 mm/s"
    )
    print("| h/l, s mm | 1 % | 2 % | 3 % | 5 % |")
    print("|---|---|---|---|---|")
    speeds = (200.0, 400.0)
    for name in reference_traces.names():
        cells = [
            " / ".join(str(below.get((name, f, v), "-")) for v in speeds) for f in (0.01, 0.02, 0.03, 0.05)
        ]
        print(f"| {name[1:6]}, {name.split('_s')[1]} | " + " | ".join(cells) + " |")


def unknown_t_table(seeds: int) -> None:
    """The default (exact mode's whole-trace fit) on plots whose plan gives no t: the fit alone with
    the stems found, with its own count from the trace's span, and the default (the better of both;
    no EI where exact mode does not solve a row of unknown length: a chain still growing at the
    table's 12 stems, the dense rows)."""
    from stemflex.solver.trace_fit import fit_trace

    print(
        f"\nt unknown: whole-trace fit in exact mode, |EI error| median / max % ({seeds} phases,"
        " 18 geometries)"
    )
    print(
        "| noise | fit alone, t = stems found | fit alone, t from the span | default (the better of both) |"
    )
    print("|---|---|---|---|")
    default = ProcessingSettings(solver=SolverSettings(model="hifi"))
    traces = [reference_traces.load(n) for n in reference_traces.names()]
    for label, noise_of in _noise_levels():
        errors: dict[str, list[float]] = {"found": [], "span": [], "default": []}
        for p in traces:
            for seed in range(seeds):
                known = _live_like_plot(p, noise_of(p), seed)
                g = PlotGeometry(p.length_mm, p.height_mm, p.spacing_mm, None)
                plot = FinishedPlot(p.name, g, {}, 0, 0, 1, 1, "ended", *[getattr(known, a) for a in (
                    "force_t_s", "force_n", "position_t_s", "position_mm")])  # fmt: skip
                r = compute_plot_result(plot, default)
                x = plot.position_at_force()
                shape = {"length_mm": p.length_mm, "height_mm": p.height_mm, "spacing_mm": p.spacing_mm}
                found = len(r.peaks) if r.peaks is not None else 0
                for key, ei in (
                    (
                        "found",
                        fit_trace(x, plot.force_n, stems=found or None, model="hifi", **shape).ei_n_mm2,
                    ),
                    ("span", fit_trace(x, plot.force_n, stems=None, model="hifi", **shape).ei_n_mm2),
                    ("default", r.ei_n_mm2),
                ):
                    errors[key].append(abs(ei / p.ei_n_mm2 - 1) if np.isfinite(ei) else np.inf)
        cells = []
        for k in errors:
            e = np.array(errors[k])
            ok = e[np.isfinite(e)]
            cells.append(f"{100 * np.median(ok):.2f} / {100 * np.max(ok):.2f} ({e.size - ok.size} no EI)")
        print(f"| {label} | " + " | ".join(cells) + " |", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--no-live", action="store_true", help="only the reader alone")
    parser.add_argument("--phases", type=int, default=10, help="phases of the sample grid per geometry")
    parser.add_argument("--limit", action="store_true", help="and the detection-limit table")
    parser.add_argument("--unknown-t", action="store_true", help="and the whole-trace fit without t")
    args = parser.parse_args()
    if not args.no_live:
        live_table(args.seed)
    reader_table(args.phases)
    if args.limit:
        limit_table(args.phases)
    if args.unknown_t:
        unknown_t_table(args.phases)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
