"""SOCEM lines as the device prints them (``in|N|ms``: 0.01 in, 0.001 N) at RATE_HZ, the force with
the load cell's noise, fed to a Pipeline in the batches the live loop makes: a plot's travel and
force in process, at the device's pace or as fast as it goes (tests/test_loads_prefetch.py,
benchmarks/bench_loads_latency.py)."""

from __future__ import annotations

import time

import numpy as np
from stemflex.daemon.pipeline.core import Pipeline
from stemflex.drivers.record_batch import BATCH_WINDOW_S, RecordBatch
from stemflex.drivers.records import RawRecord, RecordKind

RATE_HZ = 400.0
NOISE_N = 0.0005  # the load cell's noise (as tests/test_live_loads.py plays it)
WALL0 = 1_780_000_000_000_000_000


class Device:
    """SOCEM lines (``in|N|ms``: 0.01 in, 0.001 N) at 400 Hz, the force with the load cell's noise."""

    def __init__(self, seed: int = 3) -> None:
        self.mono = 10**9
        self.x_mm = 0.0
        self.n = 0
        self._rng = np.random.default_rng(seed)

    def records(self, travel_mm: np.ndarray, force_n: np.ndarray) -> list[RawRecord]:
        out = []
        noisy = force_n + self._rng.normal(0.0, NOISE_N, force_n.size)
        for d, fx in zip(travel_mm.tolist(), noisy.tolist(), strict=True):
            self.mono += round(1e9 / RATE_HZ)
            self.n += 1
            line = f"{(self.x_mm + d) / 25.4:.2f}|{fx:.3f}|{self.n * 1000 // int(RATE_HZ)}".encode()
            out.append(RawRecord(RecordKind.SERIAL_LINE, self.mono, self.mono + WALL0, line))
        if travel_mm.size:
            self.x_mm += float(travel_mm[-1])
        return out

    def still(self, seconds: float) -> list[RawRecord]:
        n = int(seconds * RATE_HZ)
        return self.records(np.zeros(n), np.zeros(n))

    def now(self) -> tuple[int, int]:
        return self.mono + 1, self.mono + 1 + WALL0


def feed(pipeline: Pipeline, records: list[RawRecord], real_time: bool) -> None:
    """The records in 20 ms batches; real_time: at the pace the device sends them."""
    step = max(int(BATCH_WINDOW_S * RATE_HZ), 1)
    start = time.monotonic()
    for i in range(0, len(records), step):
        if real_time:
            time.sleep(max(start + i / RATE_HZ - time.monotonic(), 0.0))
        pipeline.on_raw_batch(RecordBatch.from_records([("socem", r) for r in records[i : i + step]]))
