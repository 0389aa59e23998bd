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

Also the reader alone (no daemon) against the reference's own per-stem truth, at more noise.

Usage: .venv/bin/python benchmarks/bench_trace_reader.py [--seed 7] [--no-live]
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
from stemflex.config.processing import PeakSettings
from stemflex.daemon.pipeline.stem_cycles import find_stem_cycles
from stemflex.daemon.replay.reprocess import SettingsChange, replay_recording

SETTINGS = '[plots]\nidle_end_s = 0\n[solver]\nmodel = "hifi"\n'
NOISE_N = 0.02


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


def reader_table(noises: tuple[float, ...], seeds: int) -> None:
    """The reader alone on the sampled traces: stems found and max / release errors vs the truth."""
    print(
        "\nreader alone, 0.2 mm sampling, noise as a fraction of the first peak, "
        f"{seeds} seeds: plots with all 8 stems / worst |max error| of the first m stems %"
    )
    from stemflex.solver import models

    for frac in noises:
        complete, worst = 0, 0.0
        total = 0
        for name in reference_traces.names():
            p = reference_traces.load(name)
            g = dict(length_mm=p.length_mm, height_mm=p.height_mm, spacing_mm=p.spacing_mm, beams=8)
            m = int(models.solve("hifi", ei_nmm2=1.0, **g).m[0])
            for seed in range(seeds):
                x, fx = p.sampled(0.2, frac * float(p.peak_fx_n[0]), seed)
                c = find_stem_cycles(x, fx, x / 200.0, p.spacing_mm, PeakSettings())
                total += 1
                if len(c) == p.stems and np.all(np.abs(c.release_x_mm - p.slip_x_mm) < 0.25 * p.spacing_mm):
                    complete += 1
                    worst = max(worst, float(np.max(np.abs(c.max_fx_n[:m] / p.peak_fx_n[:m] - 1))))
        print(
            f"  noise {100 * frac:4.1f} %: {complete}/{total} complete,"
            f" worst first-m max error {100 * worst:.2f} %"
        )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--no-live", action="store_true", help="only the reader alone")
    args = parser.parse_args()
    if not args.no_live:
        live_table(args.seed)
    reader_table((0.005, 0.01, 0.02, 0.05), seeds=3)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
