"""The stem reader on the reference model's traces, through the live path (SOCEM emulator + daemon).

The 18 geometries of the reference table (8 stems, l = 180 mm, EI = 63,000 N*mm^2; h/l 0.60 ... 0.878
x s = 10.4, 23.1, 40.0 mm; tests/data/reference_traces.npz) are played by the SOCEM emulator at
200 mm/s and 1000 lines/s (a sample every 0.2 mm) with 0.02 N noise into `stemflex run` (solver.model
= "hifi", plots started with their l, h, s and t = 8 through the control CLI). The log the daemon
wrote is then replayed (`stemflex replay`'s code) with other settings, so every column below comes
from the same recorded samples:

- `drops`: the closed-form reader (peaks.reader = "drops"), exact mode: the baseline in the same run;
- `cycles`: the stem reader (the default), exact mode fed each stem's maximum (the live rows);
- `prbm release` / `prbm max`: the closed form fed each stem's release force / its maximum;
- `auto`: solver.model = "auto" (exact mode inside its table, the PRBM outside);
- `trace`: solver.estimator = "trace" with exact mode, when stemflex.solver.trace_fit exists.

Also the reader alone (no daemon: the samples the daemon's plot holds, drawn offline at many phases
of the sample grid) against the reference's own slips and EI, at more noise.

Usage: .venv/bin/python benchmarks/bench_trace_reader.py [--seed 7] [--no-live] [--phases 10]
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import reference_traces
from reference_session import play
from stemflex.config.processing import PeakSettings, ProcessingSettings, SolverSettings
from stemflex.daemon.pipeline.plot_result import compute_plot_result
from stemflex.daemon.pipeline.tracker import FinishedPlot, PlotGeometry
from stemflex.daemon.replay.reprocess import SettingsChange, replay_recording

SETTINGS = '[plots]\nidle_end_s = 0\n[solver]\nmodel = "hifi"\n'
NOISE_N = 0.02
NOISE_FRACTIONS = (0.005, 0.01, 0.02, 0.05)  # noise sd as a fraction of the first peak


def _ei_error(row: dict[str, str], truth: float) -> str:
    v = row.get("ei_n_mm2", "")
    return f"{100 * (float(v) / truth - 1):+7.2f}" if v else "  no EI"


def _stems(row: dict[str, str]) -> int:
    cells = row.get("fx_peaks_n", "")
    return len(cells.split(";")) if cells else 0


def live_table(seed: int) -> None:
    plots = [reference_traces.load(n) for n in reference_traces.names()]
    variants = {
        "drops": ("peaks.reader=drops",),
        "prbm release": ("solver.model=prbm",),
        "prbm max": ("solver.model=prbm", "solver.peak_value=max"),
        "auto": ("solver.model=auto",),
    }
    if importlib.util.find_spec("stemflex.solver.trace_fit") is not None:
        variants["trace"] = ("solver.estimator=trace",)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        session = play(Path(tmp), plots, SETTINGS, noise_n=NOISE_N, seed=seed)
        took = time.perf_counter() - t0
        replays = {}
        for name, sets in variants.items():
            result = replay_recording([session.mcap], SettingsChange(sets=sets))
            replays[name] = {r["plot_id"]: r for r in result.rows}
    print(f"live: {len(plots)} plots through the daemon in {took:.0f} s (seed {seed}, noise {NOISE_N} N)")
    names = ["cycles", *variants]
    print("EI error % (stems found of 8):")
    print("| h/l | s mm | folds | " + " | ".join(names) + " |")
    print("|---|---|---|" + "---|" * len(names))
    worst = 0.0
    missing = 0
    for p in plots:
        live = session.rows[p.name]
        cells = [f"{_ei_error(live, p.ei_nmm2)} ({_stems(live)})"]
        for name in variants:
            row = replays[name][p.name]
            cells.append(f"{_ei_error(row, p.ei_nmm2)} ({_stems(row)})")
        if live.get("ei_n_mm2"):
            worst = max(worst, abs(float(live["ei_n_mm2"]) / p.ei_nmm2 - 1))
        else:
            missing += 1
        folds = int(np.sum(p.fold))
        print(
            f"| {p.height_mm / p.length_mm:.3f} | {p.spacing_mm:.1f} | {folds} | " + " | ".join(cells) + " |"
        )
    print(
        f"cycles + hifi (live rows): max |EI error| {100 * worst:.2f} %, plots without EI: {missing}"
        " (target < 1 %, 0)"
    )


def _live_like_plot(p: reference_traces.ReferenceTrace, noise_n: float, seed: int) -> FinishedPlot:
    """The plot the daemon holds when the SOCEM plays p (tests/reference_traces.py's `played`)."""
    x, fx, t = p.played(noise_n, seed, speed_mm_s=200.0 if seed % 2 else 400.0)
    g = PlotGeometry(p.length_mm, p.height_mm, p.spacing_mm, p.stems)
    return FinishedPlot(p.name, g, {}, 0, 0, 1, 1, "ended", t, fx, t, x)


def reader_table(seeds: int) -> None:
    """The reader alone (compute_plot_result, exact mode, no daemon) on the samples the daemon's plot
    holds (SOCEM at 200 or 400 mm/s and 1000 lines/s, 0.01 in, 1 mN, the bar standing before and
    after), at phases of the sample grid set by the seed: stems found against the reference's slips
    and EI against the reference's, with the closed-form reader (drops) as the baseline."""
    print(
        f"\nreader alone, samples as the live plot holds them, {seeds} phases per geometry"
        " (18 geometries), exact mode: plots with all 8 stems (each slip within 0.2 s of the"
        " reference's) | plots without EI | |EI error| median / max %"
    )
    print("| noise | cycles: all stems | no EI | median | max | drops: all stems | no EI | median | max |")
    print("|---|---|---|---|---|---|---|---|---|")
    cycles = ProcessingSettings(solver=SolverSettings(model="hifi"))
    drops = ProcessingSettings(solver=SolverSettings(model="hifi"), peaks=PeakSettings(reader="drops"))
    traces = [reference_traces.load(n) for n in reference_traces.names()]
    for label, noise_of in [("0.02 N", lambda p: NOISE_N)] + [
        (f"{100 * f:g} % of the 1st peak", lambda p, f=f: f * float(p.peak_fx_n[0])) for f in NOISE_FRACTIONS
    ]:
        cells = []
        for settings in (cycles, drops):
            complete, no_ei, errors = 0, 0, []
            for p in traces:
                for seed in range(seeds):
                    r = compute_plot_result(_live_like_plot(p, noise_of(p), seed), settings)
                    c = r.peaks
                    slip_mm = p.slip_x_mm - p.x_mm[0]
                    if c is not None and len(c) == p.stems:
                        complete += bool(np.all(np.abs(c.release_x_mm - slip_mm) <= 0.2 * p.spacing_mm))
                    if r.ei_n_mm2 is None or not np.isfinite(r.ei_n_mm2):
                        no_ei += 1
                    else:
                        errors.append(abs(r.ei_n_mm2 / p.ei_nmm2 - 1))
            e = 100 * np.array(errors) if errors else np.array([np.nan])
            n = len(traces) * seeds
            cells += [f"{complete}/{n}", str(no_ei), f"{np.median(e):.2f}", f"{np.max(e):.2f}"]
        print(f"| {label} | " + " | ".join(cells) + " |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--no-live", action="store_true", help="only the reader alone")
    parser.add_argument("--phases", type=int, default=10, help="phases of the sample grid per geometry")
    args = parser.parse_args()
    if not args.no_live:
        live_table(args.seed)
    reader_table(args.phases)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
