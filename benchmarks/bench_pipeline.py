"""Benchmark of the processing core: plot end -> row fsynced in plots.csv, and a long run's memory.

1. Latency: plots of 8 stems (solver curve + noise, SOCEM lines at 400 Hz and, for a CAN-rate
   plot, 2 kHz, also at a slow 10 mm/s) are fed through the real SignalChain and Pipeline; the
   time of the plot_end call (peaks, solver, CSV append + fsync) is measured, beside a bare
   append + fsync of the same row. Target: < 100 ms.
2. Long run: plots with pauses, fed at full rate (no sleeping) for --hours of simulated time
   (default 6 h, a scaled day: --hours 24 runs the whole day); RSS and live Python objects (or the
   traced heap with --tracemalloc) every simulated 10 minutes. Target: flat.
3. Throughput: CPU per record of the pipeline beside the decoder alone (SignalChain.feed_batch).
Records go in as the service hands them on: in batches of 20 ms of arrival time.

Usage: .venv/bin/python benchmarks/bench_pipeline.py [--hours H] [--plots N]
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
from stemflex.config.processing import ProcessingSettings
from stemflex.config.sources import CalibrationSettings, socem_settings
from stemflex.daemon.log.control_events import ControlEvent
from stemflex.daemon.log.topics import JsonTopic
from stemflex.daemon.pipeline.core import Pipeline
from stemflex.daemon.pipeline.plot_row import PlotRow
from stemflex.daemon.pipeline.sink import LogSink
from stemflex.daemon.results.plots_csv import PlotsCsv, csv_row
from stemflex.drivers.chain import SignalChain
from stemflex.drivers.record_batch import BATCH_WINDOW_S, RecordBatch
from stemflex.drivers.records import RawRecord, RecordKind
from stemflex.solver.curve import force_curve

WALL0 = 1_780_000_000_000_000_000  # host wall clock minus monotonic, ns
SPEED_MM_S = 100.0
GEOMETRY = {"length_mm": 180.0, "height_mm": 160.0, "spacing_mm": 30.0}  # of the curve below


class CountingSink(LogSink):
    """Counts messages (no storage: the pipeline's own memory is what is measured)."""

    def __init__(self, plots: PlotsCsv) -> None:
        super().__init__(None, plots)
        self.messages = 0
        self.last_row: dict[str, str] = {}

    def emit(self, topic: JsonTopic, message: dict[str, Any], log_time_ns: int) -> None:
        self.messages += 1

    def emit_samples(self, topic: JsonTopic, key: str, names: Any, cols: Any, log_time_ns: Any,
                     first: int, end: int) -> None:  # fmt: skip
        self.messages += end - first  # what one emit per sample counted before

    def plot_finished(self, row: PlotRow) -> None:
        self.last_row = csv_row(row)
        super().plot_finished(row)


class Device:
    """A SOCEM device printing lines: elapsed ms and distance keep counting across plots."""

    def __init__(self, rate_hz: float, seed: int, speed_mm_s: float = SPEED_MM_S) -> None:
        self.rate_hz = rate_hz
        self.dt_ns = round(1e9 / rate_hz)
        self.mono = 10**9
        self.x_mm = 0.0
        self.n = 0
        curve = force_curve(180.0, 160.0, 30.0, 8, 40000.0)
        span = float(curve.x_mm[-1]) + 30.0
        samples = int(span / speed_mm_s * rate_hz)
        self.travel = np.arange(1, samples + 1) / rate_hz * speed_mm_s
        rng = np.random.default_rng(seed)
        self.fx = (curve.value_at(self.travel - 15.0) + 0.3 + rng.normal(0.0, 0.02, samples)).tolist()
        self.travel_list = self.travel.tolist()
        self.plot_s = samples / rate_hz

    def _record(self, x_mm: float, fx_n: float) -> RawRecord:
        self.mono += self.dt_ns
        self.n += 1
        line = f"{x_mm / 25.4:.2f}|{fx_n:.3f}|{self.n * 1000 // int(self.rate_hz)}".encode()
        return RawRecord(RecordKind.SERIAL_LINE, self.mono, self.mono + WALL0, line)

    def still(self, seconds: float) -> list[RawRecord]:
        return [self._record(self.x_mm, 0.3) for _ in range(int(seconds * self.rate_hz))]

    def plot(self) -> list[RawRecord]:
        x0 = self.x_mm
        out = [self._record(x0 + d, f) for d, f in zip(self.travel_list, self.fx, strict=True)]
        self.x_mm = x0 + self.travel_list[-1]
        return out

    def event_times(self) -> tuple[int, int]:
        return self.mono + self.dt_ns // 2, self.mono + self.dt_ns // 2 + WALL0


def heap_or_objects(trace_heap: bool) -> int:
    """Traced Python heap bytes (tracemalloc, slow) or the number of live objects the GC tracks."""
    if trace_heap:
        return tracemalloc.get_traced_memory()[0]
    gc.collect()
    return len(gc.get_objects())


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def batches(records: list[RawRecord]) -> list[RecordBatch]:
    """The records in the batches the service makes of them (20 ms of arrival time each)."""
    out, run = [], []
    for record in records:
        if run and record.host_mono_ns - run[0][1].host_mono_ns >= BATCH_WINDOW_S * 1e9:
            out.append(RecordBatch.from_records(run))
            run = []
        run.append(("socem", record))
    if run:
        out.append(RecordBatch.from_records(run))
    return out


def feed(pipeline: Pipeline, records: list[RawRecord]) -> None:
    for batch in batches(records):
        pipeline.on_raw_batch(batch)


def make_pipeline(csv_path: Path) -> tuple[Pipeline, CountingSink]:
    sink = CountingSink(PlotsCsv(csv_path))
    chain = SignalChain([socem_settings("/dev/null")], CalibrationSettings())
    return Pipeline(ProcessingSettings(), sink, chain=chain), sink


def latency(tmp: Path, plots: int, rate_hz: float, speed_mm_s: float = SPEED_MM_S) -> None:
    pipeline, sink = make_pipeline(tmp / f"latency_{int(rate_hz)}_{int(speed_mm_s)}.csv")
    device = Device(rate_hz, 1, speed_mm_s)
    took = []
    feed(pipeline, device.still(0.5))  # free bar: the chain tares at start
    for k in range(plots):
        pipeline.on_control(ControlEvent.plot_start(f"L{k}", *device.event_times(), GEOMETRY))
        records = device.plot()
        feed(pipeline, records)
        end = ControlEvent.plot_end(*device.event_times())
        t0 = time.perf_counter()
        pipeline.on_control(end)
        took.append(time.perf_counter() - t0)
        feed(pipeline, device.still(0.5))
    # baseline: append + fsync of the same row to a fresh file, nothing computed
    bare = PlotsCsv(tmp / f"bare_{int(rate_hz)}_{int(speed_mm_s)}.csv")
    row = sink.last_row
    base = []
    for k in range(plots):
        t0 = time.perf_counter()
        bare.append({**row, "plot_id": f"B{k}"})
        base.append(time.perf_counter() - t0)
    med, base_med = statistics.median(took), statistics.median(base)
    print(
        f"plot end -> row fsynced, {len(records)} samples ({device.plot_s:.1f} s at {rate_hz:.0f} Hz), "
        f"{plots} plots: median {med * 1e3:.1f} ms, max {max(took) * 1e3:.1f} ms; bare append+fsync "
        f"median {base_med * 1e3:.2f} ms (ratio {med / base_med:.1f}x); target < 100 ms: "
        f"{'met' if max(took) < 0.1 else 'NOT met'}"
    )
    status = pipeline.status()["last_result"]
    print(f"  last plot: m={status['m']} u={status['u']} ei={status['ei_n_mm2']:.0f} flags={status['flags']}")


def feed_cycle(pipeline: Pipeline, device: Device, plot_no: int, pause_s: float) -> int:
    """One plot and the pause before it; returns the records fed."""
    records = device.still(pause_s)
    feed(pipeline, records)
    pipeline.on_control(ControlEvent.plot_start(f"D{plot_no}", *device.event_times(), GEOMETRY))
    plot = device.plot()
    feed(pipeline, plot)
    pipeline.on_control(ControlEvent.plot_end(*device.event_times()))
    return len(records) + len(plot)


def throughput(tmp: Path, seconds: float) -> None:
    """CPU per record of the whole pipeline beside the decoder alone and the record generation."""
    rate, pause_s = 400.0, 20.0
    device = Device(rate, 3)
    cycles = max(1, int(seconds / (pause_s + device.plot_s)))
    t0 = time.process_time()
    generated = sum(len(device.still(pause_s)) + len(device.plot()) for _ in range(cycles))
    gen = (time.process_time() - t0) / generated
    pipeline, _ = make_pipeline(tmp / "throughput.csv")
    device = Device(rate, 3)
    t0 = time.process_time()
    fed = sum(feed_cycle(pipeline, device, k, pause_s) for k in range(cycles))
    per = (time.process_time() - t0) / fed - gen
    chain = SignalChain([socem_settings("/dev/null")], CalibrationSettings())
    device = Device(rate, 3)
    t0 = time.process_time()
    n = 0
    for _ in range(cycles):
        for batch in batches(device.still(pause_s) + device.plot()):
            chain.feed_batch(batch)
            n += len(batch)
    decoder = (time.process_time() - t0) / n - gen
    print(
        f"throughput: {fed} records ({cycles} plots + pauses): pipeline {per * 1e6:.1f} us/record "
        f"({1 / per:.0f} records/s), decoder alone {decoder * 1e6:.1f} us/record (ratio "
        f"{per / decoder:.1f}x), record generation {gen * 1e6:.1f} us/record (subtracted); "
        f"CPU share at 400 Hz: {per * rate * 100:.1f} % of a core, at 2+2 kHz about "
        f"{per * 4000 * 100:.0f} %"
    )


def long_run(tmp: Path, hours: float, trace_heap: bool) -> None:
    pipeline, sink = make_pipeline(tmp / "day.csv")
    device = Device(400.0, 2)
    pause_s = 20.0  # the bar stands still between plots (turning into the next plot)
    total_s = hours * 3600.0
    t_sim, next_mark, plot_no, records = 0.0, 0.0, 0, 0
    marks: list[tuple[float, int, int]] = []
    if trace_heap:
        tracemalloc.start()
    wall0 = time.perf_counter()
    while t_sim < total_s:
        if t_sim >= next_mark:
            marks.append((t_sim / 3600.0, rss_bytes(), heap_or_objects(trace_heap)))
            next_mark += 600.0
        records += feed_cycle(pipeline, device, plot_no, pause_s)
        plot_no += 1
        t_sim += pause_s + device.plot_s
    wall = time.perf_counter() - wall0
    marks.append((t_sim / 3600.0, rss_bytes(), heap_or_objects(trace_heap)))
    if trace_heap:
        tracemalloc.stop()
    print(
        f"long run: {t_sim / 3600:.2f} h simulated ({'scaled day' if hours < 24 else 'full day'}) in "
        f"{wall:.0f} s, {plot_no} plots, {records} records; memory every 10 simulated min "
        f"(printed every hour):"
    )
    what = "Python heap KiB" if trace_heap else "live objects"
    print(f"  simulated h   RSS MiB   {what}")
    for i, (h, rss, heap) in enumerate(marks):
        if i % 6 == 0 or i == len(marks) - 1:
            print(f"  {h:10.2f}  {rss / 2**20:8.1f}  {heap / (1024 if trace_heap else 1):14.1f}")
    first, last = marks[1] if len(marks) > 2 else marks[0], marks[-1]
    rss_all = [m[1] for m in marks[1:]] or [first[1]]
    print(
        f"  after the first 10 min: {what} {last[2] - first[2]:+d} ({last[2] / max(first[2], 1):.3f}x), "
        f"RSS {(last[1] - first[1]) / 2**20:+.1f} MiB "
        f"(range {(max(rss_all) - min(rss_all)) / 2**20:.1f} MiB); "
        f"rows in plots.csv: {len(sink.plots.keys())}"  # type: ignore[union-attr]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=6.0, help="simulated hours (24: a day)")
    parser.add_argument("--tracemalloc", action="store_true", help="trace the Python heap (about 3x slower)")
    parser.add_argument("--plots", type=int, default=20, help="plots timed for the latency")
    parser.add_argument("--dir", default=None, help="folder for the CSV files (the fsync cost is the disk's)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(dir=args.dir) as d:
        tmp = Path(d)
        latency(tmp, args.plots, 400.0)
        latency(tmp, max(args.plots // 4, 3), 2000.0)
        latency(tmp, 3, 2000.0, 10.0)  # a slow pass: 33 s of plot at 2 kHz
        throughput(tmp, 300.0)
        long_run(tmp, args.hours, args.tracemalloc)


if __name__ == "__main__":
    main()
