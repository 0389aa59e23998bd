"""Sessions of plots as the pipeline receives them: raw records encoded exactly as the SOCEM device
prints its lines (docs/facts.md §3: ``<distance in>|<force N>|<elapsed ms>``, inches with 2 decimals,
newtons with 3), control events and gaps, in log-time order. Traces come from the solver's
``force_curve`` (the model with a known EI) plus seeded Gaussian noise and a load-cell offset.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from stemflex.config.processing import ProcessingSettings, SolverSettings
from stemflex.config.sources import CalibrationSettings, socem_settings
from stemflex.daemon.log.control_events import ControlEvent
from stemflex.daemon.pipeline.core import Pipeline
from stemflex.daemon.results.memory_sink import MemorySink
from stemflex.drivers.acquisition import Gap
from stemflex.drivers.chain import SignalChain
from stemflex.drivers.records import RawRecord, RecordKind
from stemflex.solver.curve import ForceCurve

MM_PER_IN = 25.4
WALL0_NS = 1_780_000_000_000_000_000  # 2026-05-28T20:26:40Z
MONO0_NS = 5_000_000_000


def socem_line(x_mm: float, fx_n: float, elapsed_ms: int) -> bytes:
    return f"{x_mm / MM_PER_IN:.2f}|{fx_n:.3f}|{elapsed_ms}".encode()


@dataclass
class Session:
    """Builds the inputs of a run. Times in s since the device started (``elapsed``)."""

    rate_hz: float = 400.0  # SOCEM prints a line about every 2.5 ms
    speed_mm_s: float = 100.0
    sigma_n: float = 0.02  # load-cell noise
    offset_n: float = 0.3  # load-cell zero offset (tared away by the chain at start)
    seed: int = 0
    items: list[tuple[str, Any]] = field(default_factory=list)
    t_s: float = 0.0
    x_mm: float = 0.0
    truth: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    def _mono(self, t_s: float) -> int:
        return MONO0_NS + round(t_s * 1e9)

    def _records(self, t: np.ndarray, x: np.ndarray, fx: np.ndarray, keep: np.ndarray | None = None) -> None:
        noisy = fx + self.offset_n + self._rng.normal(0.0, self.sigma_n, fx.size)
        for i in range(t.size):
            if keep is not None and not keep[i]:
                continue
            mono = self._mono(t[i])
            line = socem_line(x[i], noisy[i], int(t[i] * 1000.0))
            self.items.append(("raw", self._record(mono, line)))

    def _record(self, mono: int, line: bytes) -> RawRecord:
        return RawRecord(RecordKind.SERIAL_LINE, mono, mono - MONO0_NS + WALL0_NS, line)

    def still(self, seconds: float) -> None:
        """The bar stands still (the device keeps printing)."""
        n = max(round(seconds * self.rate_hz), 0)
        t = self.t_s + self.dt * np.arange(1, n + 1)
        self._records(t, np.full(n, self.x_mm), np.zeros(n))
        if n:
            self.t_s = float(t[-1])

    def control(self, event: Callable[[int, int], ControlEvent]) -> ControlEvent:
        mono = self._mono(self.t_s + self.dt / 2)
        ev = event(mono, mono - MONO0_NS + WALL0_NS)
        self.items.append(("control", ev))
        return ev

    def wall_ns(self, t_s: float) -> int:
        return self._mono(t_s) - MONO0_NS + WALL0_NS

    def plot(
        self,
        plot_id: str,
        curve: ForceCurve,
        *,
        overrides: Mapping[str, float | int] | None = None,
        extra: Mapping[str, str] | None = None,
        end: bool = True,
        lead_mm: float = 15.0,
        tail_mm: float = 15.0,
        drop_s: tuple[float, float] | None = None,
        back_mm: float = 0.0,
        garbage: int = 0,
        inject: tuple[bytes, ...] = (),
        gap: bool = False,
    ) -> None:
        """One plot: start event, the bar travels the curve (with free travel before and after),
        then an end event unless ``end`` is False. Faults on purpose: ``drop_s`` (no records in that
        window, s after the plot's start), ``back_mm`` (the encoder goes back that far half way),
        ``garbage`` (that many undecodable lines), ``inject`` (these lines), ``gap`` (a source gap
        item inside the plot)."""
        self.control(lambda m, w: ControlEvent.plot_start(plot_id, m, w, overrides, extra))
        start_t, start_x = self.t_s, self.x_mm
        span = lead_mm + float(curve.x_mm[-1]) + tail_mm
        n = int(span / self.speed_mm_s * self.rate_hz)
        rel_t = self.dt * np.arange(1, n + 1)
        travel = rel_t * self.speed_mm_s
        if back_mm:
            half = n // 2
            travel[half:] -= back_mm  # the encoder slips back once
        fx = curve.value_at(travel - lead_mm)
        keep = None
        if drop_s is not None:
            keep = ~((rel_t >= drop_s[0]) & (rel_t < drop_s[1]))
        t = start_t + rel_t
        x = start_x + travel
        lines = [b"\x00\xffgarbage|" + bytes([65 + k % 26]) for k in range(garbage)] + list(inject)
        if lines or gap:
            half = n // 2
            self._records(t[:half], x[:half], fx[:half], None if keep is None else keep[:half])
            for k, line in enumerate(lines):
                mono = self._mono(t[half - 1] + (k + 1) * self.dt / (len(lines) + 1))
                self.items.append(("raw", self._record(mono, line)))
            if gap:
                g0 = self._mono(t[half - 1])
                gap_item = Gap("socem", g0, g0 + 1, "lost")
                self.items.append(("gap", gap_item))
            self._records(t[half:], x[half:], fx[half:], None if keep is None else keep[half:])
        else:
            self._records(t, x, fx, keep)
        self.truth.append({"plot_id": plot_id, "start_t_s": start_t, "end_t_s": float(t[-1])})
        self.t_s, self.x_mm = float(t[-1]), float(x[-1])
        if end:
            self.control(lambda m, w: ControlEvent.plot_end(m, w))

    def run(
        self, processing: ProcessingSettings | None = None, sink: MemorySink | None = None
    ) -> tuple[Pipeline, MemorySink]:
        """Feed everything through the real SignalChain (socem profile) into a Pipeline."""
        sink = sink if sink is not None else MemorySink(keep_samples=False)
        chain = SignalChain([socem_settings("/dev/null")], CalibrationSettings())
        # the traces are the closed form's own: solved by the model that drew them, unless told
        closed_form = ProcessingSettings(solver=SolverSettings(model="prbm"))
        pipeline = Pipeline(processing or closed_form, sink, chain=chain)
        for kind, item in self.items:
            if kind == "raw":
                pipeline.on_raw("socem", item)
            elif kind == "control":
                pipeline.on_control(item)
            else:
                pipeline.on_gap(item)
        pipeline.finish(self._mono(self.t_s + 1.0))
        return pipeline, sink
