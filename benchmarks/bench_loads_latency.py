"""Plot end -> row with heads, own weight and friction, as the live daemon runs it, and its accuracy.

A session of N plots, each its own wheat-like geometry (l 600-1000 mm, h/l 0.5-0.85, 3-8 stems,
s 8-25 mm and s/l >= 0.012 (the table's range), heads 1-4 g, stems 0.5-1.5 g, mu 0-0.3, EI lognormal
around 40,000 N*mm^2, CV 25 %),
through a real Pipeline with the live bound (2 s) and the worker process (`loads_worker`), the nodes
asked at each plot start (`loads_ahead`): plot start -> the bar's travel in real time (the plot's
travel at 150-400 mm/s, the field's speeds, plus 1 s standing before) -> plot end -> --pause s (20: the
cart moving on to the next plot) -> the next plot's start. The plots are a plan's rows: the daemon asks
the nodes of the open plot and of the plan's next PLAN_AHEAD plots at each start (--no-plan: plots
started one by one, only the open plot's). Each plot's trace
is a saw tooth of t stems whose every peak is the first stem's Fx peak of a direct reference run
(first stem only, --direct-segments, 24 by default) at the plot's EI and loads, printed by the SOCEM
lines (0.01 in, 0.001 N, noise 0.5 mN): the EI read is then exact mode's own against that direct run,
give or take the print's 0.001 N (0.1-0.3 % of these peaks).

Prints per plot the wall time of the plot end (the pipeline's on_control: solve, row), whether it
was pending, and the EI error; then median/p90 of the latency, the worker's nodes and CPU. The
direct runs are made first (their CPU counted apart). --cold-twice replays the same session with
the ratios kept on disk (a restart): the cost once a season's geometries are known.

    nice python benchmarks/bench_loads_latency.py [--plots N] [--seed S] [--direct-segments 24]
        [--ratio-segments 12] [--cold-twice] [--no-prefetch] [--no-stand-in] [--baseline]
"""

from __future__ import annotations

import argparse
import itertools
import math
import resource
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from socem_device import RATE_HZ, Device, feed
from stemflex.config.processing import ProcessingSettings
from stemflex.config.sources import CalibrationSettings, socem_settings
from stemflex.daemon.log.control_events import ControlEvent
from stemflex.daemon.pipeline.core import Pipeline
from stemflex.daemon.pipeline.loads_ahead import PLAN_AHEAD
from stemflex.daemon.pipeline.loads_bound import LIVE_LOADS_BOUND_S
from stemflex.daemon.pipeline.loads_worker import RatioWorker
from stemflex.daemon.results.memory_sink import MemorySink
from stemflex.drivers.chain import SignalChain
from stemflex.solver import loads_exact, models
from stemflex.solver.hifi_row import run_row
from stemflex.solver.loads_store import RatioStore
from wheat_plots import Plot, design, overrides_of


def direct_peak(p: Plot, segments: int) -> float:
    """The first stem's Fx peak (N) of a direct reference run at the plot's EI and loads."""
    w, q, mu = p.loads.dimensionless(p.ei_n_mm2, p.length_mm)
    tr = run_row(p.height_mm / p.length_mm, p.spacing_mm / p.length_mm, p.stems, segments=segments,
                 first_only=True, head=w, stem_weight=q, bar_friction=mu)  # fmt: skip
    return float(tr.peak_fx[0]) * p.ei_n_mm2 / p.length_mm**2


def saw_tooth(p: Plot) -> tuple[np.ndarray, np.ndarray]:
    """Travel (mm) and force (N): t stems, each peaking at the direct peak, slips s apart from 0.4 l
    (the first stem's push over the 0.15 l before it; each next one from 0.6 of the peak)."""
    first = 0.4 * p.length_mm
    slips = first + p.spacing_mm * np.arange(p.stems)
    x = np.arange(0.0, slips[-1] + 60.0, 0.25)
    f = np.zeros_like(x)
    touch = slips[0] - 0.15 * p.length_mm  # the bar meets the first stem, then pushes it to its slip
    rise = (x > touch) & (x <= slips[0])
    f[rise] = p.peak_n * (x[rise] - touch) / (slips[0] - touch)
    for a, b in itertools.pairwise(slips):
        sel = (x > a) & (x <= b)
        f[sel] = p.peak_n * (0.6 + 0.4 * (x[sel] - a) / (b - a))
    return x, f


def session(
    plots: list[Plot], data: Path, pause_s: float, plan: bool, settle: bool = True, prefetch: bool = True,
    stand_in: bool = True,
) -> list[tuple[Plot, float, dict[str, str]]]:
    """The plots through a live-like pipeline; (plot, plot end wall s, row) each. plan: the plots
    are a plan's rows, the next PLAN_AHEAD's nodes asked at each start (as the daemon does);
    prefetch: the open plot solved ahead while the bar travels (`loads_prefetch`, as the daemon does);
    stand_in: a node not done by the bound stood in for across geometries (`loads_surrogate`)."""
    sink = MemorySink(keep_samples=False)
    chain = SignalChain([socem_settings("/dev/null")], CalibrationSettings())
    solver = {"loads_solve_ahead": prefetch, "loads_approximate_live": stand_in}
    processing = ProcessingSettings.model_validate({"solver": solver})
    pipeline = Pipeline(processing, sink, chain=chain)
    pipeline.loads_bound_s = LIVE_LOADS_BOUND_S
    store = RatioStore(data)
    store.load()
    worker = pipeline.loads_worker = RatioWorker(store).start()
    device = Device()
    out = []
    at = [0]
    if plan:
        pipeline.upcoming = lambda: [overrides_of(q) for q in plots[at[0] : at[0] + PLAN_AHEAD]]
        pipeline.ask_ahead()  # the daemon's start with a plan
    try:
        feed(pipeline, device.still(1.0), False)
        for k, p in enumerate(plots):
            at[0] = k + 1
            pipeline.on_control(ControlEvent.plot_start(p.plot_id, *device.now(), overrides_of(p)))
            feed(pipeline, device.still(1.0), True)  # the free bar's stand
            x, f = saw_tooth(p)
            t = x / p.speed_mm_s
            travel = np.interp(np.arange(0.0, t[-1], 1.0 / RATE_HZ), t, x)
            feed(pipeline, device.records(travel, np.interp(travel, x, f)), True)
            t0 = time.perf_counter()
            pipeline.on_control(ControlEvent.plot_end(*device.now()))
            took = time.perf_counter() - t0
            out.append((p, took, sink.rows[-1]))
            feed(pipeline, device.still(pause_s), True)  # the cart moves on to the next plot
        t0 = time.monotonic()
        while settle and any(th.name.startswith("loads-") for th in threading.enumerate()):
            time.sleep(0.2)  # the pending plots' background solves: the daemon keeps running
        print(f"  the pending plots' nodes done {time.monotonic() - t0:.0f} s after the last plot")
    finally:
        worker.close()
    print(f"  worker: {worker.counts}")
    return out


def report(rows: list[tuple[Plot, float, dict[str, str]]], label: str) -> float:
    """Prints the session's plots and figures; returns the median plot end -> row (s)."""
    print(f"{label}:\nplot  l mm   h/l   s mm  t  EI true  head g stem g  mu     end ms  EI err %  flags")
    errors, lat = [], []
    for p, took, row in rows:
        ei = float(row["ei_n_mm2"]) if row["ei_n_mm2"] else math.nan
        err = 100.0 * (ei / p.ei_n_mm2 - 1.0)
        if math.isfinite(err):
            errors.append(abs(err))
        lat.append(took)
        print(f"{p.plot_id:<5} {p.length_mm:<6g} {p.height_mm / p.length_mm:.3f} {p.spacing_mm:<5g} "
              f"{p.stems}  {p.ei_n_mm2:<8.0f} {p.loads.head_mass_g:<6g} {p.loads.stem_mass_g:<6g} "
              f"{p.loads.bar_friction:<6g} {1e3 * took:6.0f}  {err:+8.3f}  {row['flags']}")  # fmt: skip
    p90 = float(np.percentile(lat, 90))
    print(f"plot end -> row: median {1e3 * statistics.median(lat):.0f} ms, p90 {1e3 * p90:.0f} ms, "
          f"max {1e3 * max(lat):.0f} ms over {len(lat)} plots; {sum(x <= 0.25 for x in lat)} within 250 ms; "
          f"pending {sum('loads_pending' in r['flags'] for *_, r in rows)}, "
          f"stood in for {sum('loads_approximate' in r['flags'] for *_, r in rows)}")  # fmt: skip
    if errors:
        print(f"|EI error| against direct runs: max {max(errors):.3f} %, "
              f"mean {statistics.mean(errors):.3f} % over {len(errors)} plots with an EI")  # fmt: skip
    return statistics.median(lat)


def exact_mode_at_the_direct_peaks(plots: list[Plot]) -> None:
    """Exact mode fed each direct run's peak itself (no trace, no reader): its own error, with the
    ratios the session kept (none run here: a plot whose nodes were not kept shows nan)."""
    errors = []
    for p in plots:
        with loads_exact.time_bound(0.0):
            got = models.solve("hifi", length_mm=p.length_mm, height_mm=p.height_mm, spacing_mm=p.spacing_mm,
                               stems=p.stems, fx_peak_n=p.peak_n, loads=p.loads, errors="mark")  # fmt: skip
        errors.append(100.0 * (float(got.ei_n_mm2[0]) / p.ei_n_mm2 - 1.0))
    shown = ", ".join(f"{e:+.3f}" for e in errors)
    done = [abs(e) for e in errors if math.isfinite(e)]
    print(
        f"exact mode fed the direct peaks: EI error % {shown}"
        + (f"; max |error| {max(done):.3f} %" if done else "")
    )


def children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--plots", type=int, default=4)
    parser.add_argument("--seed", type=int, default=18)
    parser.add_argument("--direct-segments", type=int, default=24)
    parser.add_argument("--pause", type=float, default=20.0, help="s from a plot's end to the next start")
    parser.add_argument("--no-plan", action="store_true", help="plots started one by one, no plan ahead")
    parser.add_argument("--data", type=Path, help="the folder of the ratios kept (default: a new one)")
    parser.add_argument("--no-settle", action="store_true", help="close without the pending plots' nodes")
    parser.add_argument(
        "--ratio-segments",
        type=int,
        default=loads_exact.RATIO_SEGMENTS,
        help="segments of the correction runs (the shipped choice: RATIO_SEGMENTS)",
    )
    parser.add_argument(
        "--no-prefetch", action="store_true", help="no solve of the open plot ahead (loads_prefetch)"
    )
    parser.add_argument(
        "--no-stand-in", action="store_true", help="no correction across geometries past the bound"
    )
    parser.add_argument(
        "--baseline",
        action="store_true",
        help="first the same cold session without the solve ahead and the stand-in, in the same run",
    )
    parser.add_argument("--cold-twice", action="store_true", help="run the session again from the disk cache")
    args = parser.parse_args()
    plots = design(args.plots, args.seed)
    loads_exact.RATIO_SEGMENTS = args.ratio_segments  # the keys carry it: the worker runs what they say
    t0 = time.process_time()
    for p in plots:
        p.peak_n = direct_peak(p, args.direct_segments)
    print(f"direct runs ({args.direct_segments} segments): {time.process_time() - t0:.1f} s CPU")
    base = math.nan
    if args.baseline:
        with tempfile.TemporaryDirectory() as tmp:
            loads_exact.forget_kept()
            rows = session(plots, Path(tmp), args.pause, not args.no_plan, not args.no_settle, prefetch=False,
                           stand_in=False)  # fmt: skip
            base = report(rows, "baseline, cold, no solve ahead of the plot end, no stand-in")
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data if args.data is not None else Path(tmp)
        loads_exact.forget_kept()
        c0, p0 = children_cpu_s(), time.process_time()
        label = "cold (a new season: no ratio kept)" if args.data is None else f"the ratios kept in {data}"
        rows = session(plots, data, args.pause, not args.no_plan, not args.no_settle, not args.no_prefetch,
                       not args.no_stand_in)  # fmt: skip
        median = report(rows, label)
        print(f"  CPU: worker {children_cpu_s() - c0:.1f} s, daemon process {time.process_time() - p0:.1f} s")
        if args.baseline:
            print(f"median plot end -> row against the baseline: x{median / base:.3f}")
        exact_mode_at_the_direct_peaks(plots)
        if args.cold_twice:
            loads_exact.forget_kept()  # a restart: only the disk holds the ratios
            report(session(plots, data, args.pause, not args.no_plan), "restarted (ratios from disk)")


if __name__ == "__main__":
    main()
