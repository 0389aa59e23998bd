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
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np
from stemflex.config.processing import ProcessingSettings
from stemflex.daemon.log.control_events import ControlEvent
from stemflex.daemon.pipeline import output_topics as topics
from stemflex.daemon.pipeline.loads_ahead import EiPrior, interleave, nodes_for
from stemflex.daemon.pipeline.loads_bound import compute_bounded
from stemflex.daemon.pipeline.loads_prefetch import LoadsPrefetch
from stemflex.daemon.pipeline.output_topics import CalibrationMessage, RejectedRecord
from stemflex.daemon.pipeline.plot_record import PROCESSING_ERROR
from stemflex.daemon.pipeline.plot_result import PlotResult, plot_event
from stemflex.daemon.pipeline.sink import PipelineSink
from stemflex.daemon.pipeline.tracker import (
    ZERO_WINDOW,
    OpenPlot,
    PlotGeometry,
    plot_attempt,
    plot_friction_fit,
    plot_loads,
)
from stemflex.drivers.acquisition import Gap
from stemflex.drivers.calibration import SpanCalibration, known_weight_n
from stemflex.drivers.chain import ChainOutput, SampleColumns
from stemflex.drivers.record_batch import RecordBatch
from stemflex.drivers.records import RawRecord, Rejection, Signal

if TYPE_CHECKING:
    from stemflex.config.settings import Settings
    from stemflex.daemon.pipeline.loads_worker import RatioWorker

log = logging.getLogger(__name__)


class Chain(Protocol):
    """What the pipeline needs of stemflex.drivers.chain.SignalChain."""

    def feed_batch(self, batch: RecordBatch) -> ChainOutput: ...

    def tare(self) -> dict[str, Any]: ...

    def calibration(self) -> dict[str, Any]: ...

    def calibrate(self, known_n: float, device_factor_after: int | None = None) -> SpanCalibration: ...


# where the open plot ends inside a batch: (record index, reason, end time s, keep samples until s)
_PlotEnd = tuple[int, str, float, float | None]


class Pipeline:
    """``Pipeline(settings, sink)``: settings is the daemon's Settings (``.processing``, ``.sources``,
    ``.calibration``); or pass a ProcessingSettings and a ready ``chain=``."""

    def __init__(
        self, settings: Settings | ProcessingSettings, sink: PipelineSink, *, chain: Chain | None = None
    ) -> None:
        if isinstance(settings, ProcessingSettings):
            processing = settings
            if chain is None:
                raise TypeError("Pipeline(ProcessingSettings, ...) needs a chain=")
        else:
            processing = settings.processing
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
        self.last_span: SpanCalibration | str | None = None  # the last span calibration, or why not
        self._last_position: tuple[float, float] | None = None  # (t_s, mm)
        self._wall_minus_mono_ns = 0  # from the latest record / event
        self._last_mono_ns = 0
        self.live_force_n: float | None = None  # the last force sample (N), plot open or not
        empty = np.empty(0)
        self._recent: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] = (empty, empty, empty, empty)
        self.zero_offset_n: float | None = None  # the last plot's free-bar force (N); None after a tare
        # the live daemon bounds the loads' reference runs of a plot end (loads_bound); replay does not
        self.loads_bound_s: float | None = None
        # live: the worker process of the loads' reference runs, asked at each plot start (loads_ahead)
        self.loads_worker: RatioWorker | None = None
        self.ei_prior = EiPrior()  # the session's recent EIs: where a plot's loads nodes are asked
        self.prefetch = LoadsPrefetch()  # live: the open plot's solve run ahead for its nodes
        # live with a plan: the next plots' start overrides (their nodes asked after the open plot's)
        self.upcoming: Callable[[], list[Mapping[str, float | int]]] | None = None

    # -- inputs -------------------------------------------------------------------------------
    def on_raw(self, source_name: str, record: RawRecord) -> None:
        """One raw record of a source (already logged by the caller)."""
        self.on_raw_batch(RecordBatch.from_records([(source_name, record)]))

    def on_raw_batch(self, batch: RecordBatch) -> None:
        """Consecutive raw records (already logged by the caller): the same outputs as giving them
        to ``on_raw`` one by one, made with numpy over the batch."""
        n = len(batch)
        if n == 0:
            return
        self.records += n
        mono = batch.host_mono_ns
        if not self._calibration_sent:
            self._emit_calibration("start", self.chain.calibration(), int(mono[0]))
        out = self._feed(batch)
        self.samples["force"] += len(out.forces)
        self.samples["position"] += len(out.positions)
        cut = self._advance_plot(batch, out) if self.plot is not None else None
        if cut is None:
            self._emit_batch(batch, out, 0, n)
            if self.plot is not None and self.loads_worker is not None:
                wall = int(batch.host_wall_ns[-1])
                self.prefetch.poll(self.plot, self.processing, self.loads_worker, int(mono[-1]), wall)
        else:
            end_record, reason, end_t_s, until = cut
            self._emit_batch(batch, out, 0, end_record + 1)
            now = int(mono[end_record])
            wall_minus_mono = int(batch.host_wall_ns[end_record]) - now
            self._end_plot(round(end_t_s * 1e9), round(end_t_s * 1e9) + wall_minus_mono, reason, now, until)
            self._emit_batch(batch, out, end_record + 1, n)
        self._clock(int(mono[-1]), int(batch.host_wall_ns[-1]))
        if len(out.positions):
            self._last_position = (float(out.positions.t_s[-1]), float(out.positions.value[-1]))
        if len(out.forces):
            self.live_force_n = float(out.forces.value[-1])
        self._keep_recent(out)

    def _keep_recent(self, out: ChainOutput) -> None:
        """The last ZERO_WINDOW force and position samples: a plot's free-bar stand may begin
        before its start (tracker.OpenPlot.zero_offset_n)."""
        ft, fv, pt, pv = self._recent
        n = ZERO_WINDOW
        f, p = out.forces, out.positions
        if len(f):
            ft, fv = np.concatenate((ft, f.t_s))[-n:], np.concatenate((fv, f.value))[-n:]
        if len(p):
            pt, pv = np.concatenate((pt, p.t_s))[-n:], np.concatenate((pv, p.value))[-n:]
        self._recent = (ft, fv, pt, pv)

    def _feed(self, batch: RecordBatch) -> ChainOutput:
        """The chain's output; a decoder bug rejects only the records it fails on."""
        try:
            return self.chain.feed_batch(batch)
        except Exception as exc:  # a decoder bug must not stop the measurement
            if len(batch) == 1:
                log.exception("decoding a record of %s failed", batch.names[0])
                why = Rejection("decoder_error", f"{type(exc).__name__}: {exc}")
                return ChainOutput([(0, why)], SampleColumns.empty(), SampleColumns.empty())
            log.exception("decoding a batch of %d records failed: retrying one by one", len(batch))
        rejections: list[tuple[int, Rejection]] = []
        positions, forces = [], []
        for i in range(len(batch)):
            one = self._feed(RecordBatch.from_records([(batch.source_name(i), batch.record(i))]))
            rejections += [(i, why) for _, why in one.rejections]
            code = int(batch.source[i])
            positions.append(_at_record(one.positions, i, code))
            forces.append(_at_record(one.forces, i, code))
        return ChainOutput(rejections, SampleColumns.merge(positions), SampleColumns.merge(forces))

    def _advance_plot(self, batch: RecordBatch, out: ChainOutput) -> _PlotEnd | None:
        """Give the open plot the batch's samples up to where it ends, if it ends in this batch:
        (record index, reason, end time s, keep samples until s) of that end, else None."""
        plot = self.plot
        assert plot is not None
        pos, forces = out.positions, out.forces
        idle = plot.find_idle(pos.t_s, pos.value)
        if plot.first_move_k is not None and plot.forces_before_move is None:
            # a record gives its position before its force: the forces of earlier records come first
            first = int(np.searchsorted(forces.record, pos.record[plot.first_move_k]))
            plot.forces_before_move = plot.force_samples + first
        overdue = plot.first_overdue(forces.t_s)
        cut: _PlotEnd | None = None
        if idle is not None:
            cut = (int(pos.record[idle[0]]), "idle", idle[1], idle[1])
        if overdue is not None and (cut is None or int(forces.record[overdue]) < cut[0]):
            # open far too long (forgotten): end it so memory stays bounded; flagged plot_too_long
            cut = (int(forces.record[overdue]), "max_duration", float(forces.t_s[overdue]), None)
        if cut is None:
            plot.add_positions(pos.t_s, pos.value)
            plot.add_forces(forces.t_s, forces.value)
            for _, why in out.rejections:
                plot.add_rejection(why.reason, why.detail)
            return None
        end_record, reason = cut[0], cut[1]
        # a record gives its position before its force(s): an idle end comes before its force
        n_pos = int(np.searchsorted(pos.record, end_record, side="right"))
        if reason == "idle":
            n_force = int(np.searchsorted(forces.record, end_record))
        else:  # max_duration: cut at the overdue force sample
            assert overdue is not None
            n_force = overdue + 1
        plot.add_positions(pos.t_s[:n_pos], pos.value[:n_pos])
        plot.add_forces(forces.t_s[:n_force], forces.value[:n_force])
        for i, why in out.rejections:
            if i < end_record:
                plot.add_rejection(why.reason, why.detail)
        return cut

    def _emit_batch(self, batch: RecordBatch, out: ChainOutput, first: int, end: int) -> None:
        """The rejections and samples of records ``first..end-1`` to the sink."""
        if first >= end:
            return
        mono = batch.host_mono_ns
        for i, why in out.rejections:
            if first <= i < end:
                self._reject(batch.source_name(i), why, int(mono[i]))
        for topic, key, cols in (
            (topics.SAMPLES_POSITION, "position_mm", out.positions),
            (topics.SAMPLES_FORCE, "force_n", out.forces),
        ):
            a, b = np.searchsorted(cols.record, (first, end))
            if b > a:
                self.sink.emit_samples(topic, key, batch.names, cols, mono, int(a), int(b))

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
            self.zero_offset_n = None  # the zero is new: known again from the next plot's stand
            # and the free-bar window starts again: samples of the old zero would give a false offset
            empty = np.empty(0)
            self._recent = (empty, empty, empty, empty)
            self._emit_calibration("tare", calibration, now)
        elif event.kind == "calibrate":
            self._calibrate(event, now)

    def _calibrate(self, event: ControlEvent, now: int) -> None:
        """The load cell's span from the known weight on it (drivers.calibration.span_calibration);
        ``last_span`` holds the outcome (or why it could not be made) for the command's answer."""
        assert event.known_mass_g is not None  # a calibrate event always has it
        try:
            span = self.chain.calibrate(known_weight_n(event.known_mass_g), event.device_factor)
        except ValueError as exc:
            self.last_span = str(exc)
            self._ignore("calibrate_refused", event, str(exc))
            return
        self.last_span = span
        self._emit_calibration("calibrate", {**self.chain.calibration(), "span": span.to_json()}, now)

    def on_gap(self, gap: Gap) -> None:
        """A stretch in which a source delivered nothing (live, or read back from ``/gap``)."""
        self.gaps += 1
        if self.plot is not None and gap.end_mono_ns >= self.plot.start_mono_ns:
            self.plot.gaps += 1
            log.warning("gap in %s during plot %s (%s)", gap.source, self.plot.plot_id, gap.reason)

    def finish(self, t_mono_ns: int) -> None:
        """End of input (shutdown, end of a replayed log): an open plot ends as interrupted."""
        if self.plot is not None:
            self._end_plot(t_mono_ns, t_mono_ns + self._wall_minus_mono_ns, "interrupted", t_mono_ns)

    @property
    def open_plot_id(self) -> str | None:
        """The id of the plot open now; None between plots."""
        return None if self.plot is None else self.plot.plot_id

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
                "beams": self.plot.geometry.stems,
            }
        return {
            "state": "plot" if self.plot is not None else "idle",
            "plot": plot,
            "plots_finished": self.plots_finished,
            "last_result": None if self.last_result is None else self.last_result.result_message().to_json(),
            "records": self.records,
            "samples": dict(self.samples),
            "position_mm": None if self._last_position is None else self._last_position[1],  # bar, last seen
            "live_force_n": self.live_force_n,
            "zero_offset_n": self.zero_offset_n,
            "tare_due": self.zero_offset_n is not None
            and abs(self.zero_offset_n) > self.processing.plots.tare_due_n,
            "rejected": dict(self.rejected),
            "ignored_events": dict(self.ignored_events),
            "gaps": self.gaps,
            "last_processing_s": self.last_processing_s,
            "loads": self._loads_status(),
        }

    def _loads_status(self) -> dict[str, Any] | None:
        """The loads' reference runs of the live worker (None without one: a replay, or no loads):
        how many wait, are computed or failed, and how often the open plot was solved ahead."""
        worker = self.loads_worker
        if worker is None:
            return None
        counts = dict(worker.counts)
        return {"runs_waiting": worker.waiting(), "runs_computed": counts["computed"],
                "runs_failed": counts["failed"], "solves_ahead": self.prefetch.solves}  # fmt: skip

    # -- internals ----------------------------------------------------------------------------
    def _clock(self, mono_ns: int, wall_ns: int) -> None:
        self._wall_minus_mono_ns = wall_ns - mono_ns
        self._last_mono_ns = mono_ns

    def _wall_at(self, t_s: float) -> int:
        return round(t_s * 1e9) + self._wall_minus_mono_ns

    def _emit_calibration(
        self, cause: Literal["start", "tare", "calibrate"], calibration: dict[str, Any], now: int
    ) -> None:
        self._calibration_sent = True
        message = CalibrationMessage(cause=cause, calibration=calibration)
        self.sink.emit(topics.CALIBRATION, message.to_json(), now)

    def _reject(self, source_name: str, rejection: Rejection, now: int) -> None:
        self.rejected[rejection.reason] = self.rejected.get(rejection.reason, 0) + 1
        self.sink.emit(
            topics.REJECTION,
            RejectedRecord(
                source=source_name, reason=rejection.reason, detail=rejection.detail, t_mono_ns=now
            ).to_json(),
            now,
        )

    def _ignore(self, reason: str, event: ControlEvent, detail: str = "") -> None:
        self.ignored_events[reason] = self.ignored_events.get(reason, 0) + 1
        log.warning("control event %s ignored: %s %s", event.kind, reason, detail)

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
            loads=plot_loads(self.processing.plots, event.overrides),
            attempt=plot_attempt(event.overrides),
            friction_fit=plot_friction_fit(event.overrides),
            before=self._recent,
        )
        start = plot_event("start", event.plot_id, event.t_mono_ns, event.t_wall_ns, "", geometry, 0)
        self.sink.emit(topics.PLOT, start.to_json(), event.t_mono_ns)
        if self.loads_worker is not None:
            self._ask_ahead(self.plot)

    def _ask_ahead(self, plot: OpenPlot | None) -> None:
        """The loads' nodes the open plot (and the plan's next plots) will likely need, to the worker
        while the bar travels and the cart moves on; each plot's nearest nodes first (outputs do not
        depend on it: a plot end gets the same ratios, only sooner)."""
        assert self.loads_worker is not None
        try:
            prior = self.ei_prior.value()
            plots = [] if plot is None else [(plot.geometry, plot.loads)]
            for overrides in self.upcoming() if self.upcoming is not None else []:
                geometry = PlotGeometry.resolve(self.processing.plots, overrides)
                plots.append((geometry, plot_loads(self.processing.plots, overrides)))
            lists = [nodes_for(self.processing, g, loads, prior) for g, loads in plots if not loads.none]
            keys = interleave(lists)
            queued = self.loads_worker.prepare(keys, replace=True)  # the newest plot's first
        except Exception:  # planning ahead must never stop a plot
            log.exception("the loads' nodes could not be asked ahead")
            return
        if not keys:
            return
        log.info("plot %s and %d planned: loads' nodes around EI %.0f N*mm^2: %d not kept, %d newly queued",
                 None if plot is None else plot.plot_id, len(plots) - (plot is not None), prior, len(keys),
                 queued)  # fmt: skip

    def ask_ahead(self) -> None:
        """The plan's next plots' loads nodes, before any plot starts (the daemon's start)."""
        if self.loads_worker is not None:
            self._ask_ahead(self.plot)

    def _end_plot(
        self, end_mono_ns: int, end_wall_ns: int, reason: str, now: int, until_t_s: float | None = None
    ) -> None:
        assert self.plot is not None
        plot = self.plot.finish(end_mono_ns, end_wall_ns, reason, until_t_s)
        self.plot = None
        if plot.zero_offset_n is not None:
            self.zero_offset_n = plot.zero_offset_n
        started = time.process_time()
        try:
            result = compute_bounded(plot, self.processing, self.loads_bound_s, self.loads_worker)
        except Exception as exc:  # never lose a plot: a row with the error flagged
            log.exception("computing plot %s failed", plot.plot_id)
            solver = self.processing.solver
            result = PlotResult(plot=plot, peaks=None, model=solver.model, estimator=solver.estimator)
            result.flag(PROCESSING_ERROR)
            result.error = f"{type(exc).__name__}: {exc}"
        self.last_processing_s = time.process_time() - started
        self.ei_prior.add(result.ei_n_mm2)
        end = result.end_message()
        peaks, summary = result.peaks_message(), result.result_message()
        mcap_file = self.sink.mcap_file  # the file that holds the plot's end, before its outputs rotate it
        self.sink.emit(topics.PLOT, end.to_json(), now)
        self.sink.emit(topics.PEAKS, peaks.to_json(), now)
        self.sink.emit(topics.RESULT, summary.to_json(), now)
        self.last_result = result
        self.plots_finished += 1
        self.sink.plot_finished(result.row(mcap_file))


def _at_record(cols: SampleColumns, record: int, source: int) -> SampleColumns:
    """Samples of a one-record batch placed at ``record`` of a larger batch."""
    n = len(cols)
    return SampleColumns(np.full(n, record, np.intp), np.full(n, source, np.intp), cols.t_s, cols.device_t_s,
                         cols.value)  # fmt: skip
