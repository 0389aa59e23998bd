"""The pipeline: raw records, control events and gaps in; samples, plots, peaks, results and CSV rows out.

A deterministic function of its inputs (in log-time order) and the settings: no wall clock, no
randomness, so a replay of a log reproduces the live plots.csv exactly. It only produces outputs;
the caller has logged the inputs first. Bad input is counted and logged, never raised: the live
daemon must keep measuring whatever one record or event holds.
Output log times are host monotonic ns of the input that produced them.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from typing import Any, Protocol

from stemflex.config.processing import ProcessingSettings
from stemflex.daemon import output_topics as topics
from stemflex.daemon.control_events import ControlEvent
from stemflex.daemon.plot_result import PlotResult, compute_plot_result, csv_row
from stemflex.daemon.plot_tracker import OpenPlot, PlotGeometry
from stemflex.daemon.sink import PipelineSink
from stemflex.drivers.records import RawRecord, Rejection, Sample, Signal

log = logging.getLogger(__name__)

# the signals as module constants: an enum member read off its class costs ~0.1 us on every sample
_FORCE = Signal.FORCE
_POSITION = Signal.POSITION


class Chain(Protocol):
    """What the pipeline needs of stemflex.drivers.chain.SignalChain."""

    def feed(self, source_name: str, record: RawRecord) -> list[Sample] | Rejection: ...

    def tare(self) -> dict[str, Any]: ...

    def calibration(self) -> dict[str, Any]: ...


def _gap_fields(gap: Any) -> tuple[str, int | None, int | None, str]:
    """(source, start_mono_ns, end_mono_ns, reason) of a drivers Gap or its recorded JSON dict."""
    if isinstance(gap, Mapping):
        return (
            str(gap.get("source", gap.get("source_name", ""))),
            gap.get("start_mono_ns"),
            gap.get("end_mono_ns"),
            str(gap.get("reason", "")),
        )
    return (
        str(getattr(gap, "source_name", getattr(gap, "source", ""))),
        getattr(gap, "start_mono_ns", None),
        getattr(gap, "end_mono_ns", None),
        str(getattr(gap, "reason", "")),
    )


class Pipeline:
    """``Pipeline(settings, sink)``: settings is the daemon's Settings (``.processing``, ``.sources``,
    ``.calibration``); or pass a ProcessingSettings and a ready ``chain=``."""

    def __init__(self, settings: Any, sink: PipelineSink, *, chain: Chain | None = None) -> None:
        processing = settings if isinstance(settings, ProcessingSettings) else settings.processing
        if chain is None:
            from stemflex.drivers.chain import SignalChain

            chain = SignalChain(settings.sources, settings.calibration)
        self.processing: ProcessingSettings = processing
        self.chain: Chain = chain
        self.sink = sink
        self.plot: OpenPlot | None = None
        self.last_result: PlotResult | None = None
        self.plots_finished = 0
        self.samples = {Signal.FORCE.value: 0, Signal.POSITION.value: 0}
        self.records = 0
        self.rejected: dict[str, int] = {}
        self.ignored_events: dict[str, int] = {}
        self.gaps = 0
        self.last_processing_s = 0.0  # CPU time of the last plot's result (for status, not output)
        self._calibration_sent = False
        self._last_position: tuple[float, float] | None = None  # (t_s, mm)
        self._wall_minus_mono_ns = 0  # from the latest record / event
        self._last_mono_ns = 0

    # -- inputs -------------------------------------------------------------------------------
    def on_raw(self, source_name: str, record: RawRecord) -> None:
        """One raw record of a source (already logged by the caller)."""
        self.records += 1
        now = record.host_mono_ns
        self._clock(now, record.host_wall_ns)
        if not self._calibration_sent:
            self._emit_calibration("start", self.chain.calibration(), now)
        try:
            out = self.chain.feed(source_name, record)
        except Exception as exc:  # a decoder bug must not stop the measurement
            log.exception("decoding a record of %s failed", source_name)
            out = Rejection("decoder_error", f"{type(exc).__name__}: {exc}")
        if isinstance(out, Rejection):
            self._reject(source_name, out, now)
            return
        for sample in out:
            self._sample(source_name, sample, now)

    def on_control(self, event: ControlEvent) -> None:
        """A control event (already logged by the caller)."""
        now = event.t_mono_ns
        self._clock(now, event.t_wall_ns)
        if event.kind == "plot_start":
            if self.plot is not None:  # a new plot without an end: the open one ends here
                self._end_plot(now, event.t_wall_ns, "next", now)
            self._start_plot(event)
        elif event.kind == "plot_end":
            if self.plot is None:
                self._ignore("plot_end_without_plot", event)
                return
            self._end_plot(now, event.t_wall_ns, event.reason, now)
        elif event.kind == "tare":
            try:
                calibration = self.chain.tare()
            except Exception as exc:
                log.exception("tare failed")
                self._ignore("tare_failed", event, str(exc))
                return
            if self.plot is not None:
                self.plot.tares += 1
            self._emit_calibration("tare", calibration, now)

    def on_gap(self, gap: Any) -> None:
        """A stretch in which a source delivered nothing (drivers Gap or its JSON form)."""
        self.gaps += 1
        source, _start, end, reason = _gap_fields(gap)
        if self.plot is not None and (end is None or end >= self.plot.start_mono_ns):
            self.plot.gaps += 1
            log.warning("gap in %s during plot %s (%s)", source, self.plot.plot_id, reason)

    def finish(self, t_mono_ns: int) -> None:
        """End of input (shutdown, end of a replayed log): an open plot ends as interrupted."""
        if self.plot is not None:
            self._end_plot(t_mono_ns, t_mono_ns + self._wall_minus_mono_ns, "interrupted", t_mono_ns)

    def status(self) -> dict[str, Any]:
        plot = None
        if self.plot is not None:
            plot = {
                "plot_id": self.plot.plot_id,
                "start_mono_ns": self.plot.start_mono_ns,
                "start_wall_ns": self.plot.start_wall_ns,
                "force_samples": self.plot.force_samples,
                "position_samples": self.plot.position_samples,
                "length_mm": self.plot.geometry.length_mm,
                "height_mm": self.plot.geometry.height_mm,
                "spacing_mm": self.plot.geometry.spacing_mm,
                "beams": self.plot.geometry.beams,
            }
        return {
            "state": "plot" if self.plot is not None else "idle",
            "plot": plot,
            "plots_finished": self.plots_finished,
            "last_result": None if self.last_result is None else self.last_result.result_message(),
            "records": self.records,
            "samples": dict(self.samples),
            "rejected": dict(self.rejected),
            "ignored_events": dict(self.ignored_events),
            "gaps": self.gaps,
            "last_processing_s": self.last_processing_s,
        }

    # -- internals ----------------------------------------------------------------------------
    def _clock(self, mono_ns: int, wall_ns: int) -> None:
        self._wall_minus_mono_ns = wall_ns - mono_ns
        self._last_mono_ns = mono_ns

    def _wall_at(self, t_s: float) -> int:
        return round(t_s * 1e9) + self._wall_minus_mono_ns

    def _emit_calibration(self, cause: str, calibration: dict[str, Any], now: int) -> None:
        self._calibration_sent = True
        self.sink.emit(topics.CALIBRATION, {"cause": cause, "calibration": calibration}, now)

    def _reject(self, source_name: str, rejection: Rejection, now: int) -> None:
        self.rejected[rejection.reason] = self.rejected.get(rejection.reason, 0) + 1
        if self.plot is not None:
            self.plot.add_rejection(rejection.reason, rejection.detail)
        self.sink.emit(
            topics.REJECTION,
            {"source": source_name, "reason": rejection.reason, "detail": rejection.detail, "t_mono_ns": now},
            now,
        )

    def _ignore(self, reason: str, event: ControlEvent, detail: str = "") -> None:
        self.ignored_events[reason] = self.ignored_events.get(reason, 0) + 1
        log.warning("control event %s ignored: %s %s", event.kind, reason, detail)

    def _sample(self, source_name: str, sample: Sample, now: int) -> None:
        signal = sample.signal
        if signal == _FORCE:
            self.samples["force"] += 1
            self.sink.emit(
                topics.SAMPLES_FORCE,
                {
                    "source": source_name,
                    "t_s": sample.t_s,
                    "device_t_s": sample.device_t_s,
                    "force_n": sample.value,
                },
                now,
            )
            if self.plot is not None and self.plot.add_force(sample.t_s, sample.value):
                # open far too long (forgotten): end it so memory stays bounded; flagged plot_too_long
                end_ns = round(sample.t_s * 1e9)
                self._end_plot(end_ns, self._wall_at(sample.t_s), "max_duration", now)
        elif signal == _POSITION:
            self.samples["position"] += 1
            self.sink.emit(
                topics.SAMPLES_POSITION,
                {
                    "source": source_name,
                    "t_s": sample.t_s,
                    "device_t_s": sample.device_t_s,
                    "position_mm": sample.value,
                },
                now,
            )
            self._last_position = (sample.t_s, sample.value)
            if self.plot is not None:
                idle_since = self.plot.add_position(sample.t_s, sample.value)
                if idle_since is not None:
                    end_ns = round(idle_since * 1e9)
                    self._end_plot(end_ns, self._wall_at(idle_since), "idle", now, until_t_s=idle_since)

    def _start_plot(self, event: ControlEvent) -> None:
        geometry = PlotGeometry.resolve(self.processing.plots, event.overrides)
        self.plot = OpenPlot(
            event.plot_id,
            geometry,
            event.extra,
            event.t_mono_ns,
            event.t_wall_ns,
            self.processing.plots,
            last_position=self._last_position,
        )
        self.sink.emit(
            topics.PLOT,
            {
                "event": "start",
                "plot_id": event.plot_id,
                "t_mono_ns": event.t_mono_ns,
                "t_wall_ns": event.t_wall_ns,
                "reason": "",
                "length_mm": geometry.length_mm,
                "height_mm": geometry.height_mm,
                "spacing_mm": geometry.spacing_mm,
                "beams": geometry.beams,
                "samples": 0,
            },
            event.t_mono_ns,
        )

    def _end_plot(
        self, end_mono_ns: int, end_wall_ns: int, reason: str, now: int, until_t_s: float | None = None
    ) -> None:
        assert self.plot is not None
        plot = self.plot.finish(end_mono_ns, end_wall_ns, reason, until_t_s)
        self.plot = None
        started = time.process_time()
        try:
            result = compute_plot_result(plot, self.processing)
        except Exception as exc:  # never lose a plot: a row with the error flagged
            log.exception("computing plot %s failed", plot.plot_id)
            result = PlotResult(plot=plot, peaks=None, model=self.processing.solver.model)
            result.flag("processing_error")
            result.error = f"{type(exc).__name__}: {exc}"
        self.last_processing_s = time.process_time() - started
        g = plot.geometry
        self.sink.emit(
            topics.PLOT,
            {
                "event": "end",
                "plot_id": plot.plot_id,
                "t_mono_ns": end_mono_ns,
                "t_wall_ns": end_wall_ns,
                "reason": reason,
                "length_mm": g.length_mm,
                "height_mm": g.height_mm,
                "spacing_mm": g.spacing_mm,
                "beams": g.beams,
                "samples": int(plot.force_n.size),
            },
            now,
        )
        self.sink.emit(topics.PEAKS, result.peaks_message(), now)
        self.sink.emit(topics.RESULT, result.result_message(), now)
        self.last_result = result
        self.plots_finished += 1
        self.sink.plot_finished(csv_row(result))
