"""The live loop behind `stemflex run`: devices -> MCAP (raw first) -> pipeline -> plots.csv.

One thread owns the pipeline: it takes records and gaps from the acquisition, writes each to the
MCAP log *before* the pipeline sees it, and runs the operator's commands (which arrive on the
control socket's threads and wait for the loop) between two records, recording each resulting
control event first too. So a log holds every input in the order the pipeline saw it, and replay
reproduces the live results.

systemd hears READY=1 once the devices are open and the MCAP file is started, WATCHDOG=1 every
half watchdog period only while the service is healthy (records arriving or a device being
reopened, the MCAP writer not hung, the loop turning), STATUS= lines, and STOPPING=1 on SIGTERM or
SIGINT, after which the open plot ends as interrupted, the MCAP file is finished and plots.csv is
complete before the process exits 0.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from stemflex.config.settings import Settings
from stemflex.daemon.log import topics as topics
from stemflex.daemon.log.control_events import ControlEvent, ControlEventError
from stemflex.daemon.pipeline.loads_bound import LIVE_LOADS_BOUND_S
from stemflex.daemon.results.plots_csv import PlotsCsv
from stemflex.daemon.service import log_limit
from stemflex.daemon.service.control_socket import ControlServer
from stemflex.daemon.service.data_lock import DataDirLock
from stemflex.daemon.service.health import check_health, device_check, is_hang, status_line
from stemflex.daemon.service.live_sink import LiveSink
from stemflex.daemon.service.notify import Notifier, watchdog_interval_s
from stemflex.daemon.service.parts import LiveOutputs, Screen
from stemflex.daemon.service.plot_commands import PlotCommands
from stemflex.daemon.service.plot_plan import PlotPlan
from stemflex.daemon.service.shutdown import (
    close_loads_worker,
    close_writer,
    finish_open_plot,
    retry_pending_rows,
)
from stemflex.daemon.service.startup import (
    control_server,
    open_writer,
    plan_upcoming,
    recover_unfinished,
    skip_done_plan_rows,
    start_loads_worker,
)
from stemflex.daemon.service.status_report import LoopStats, service_status
from stemflex.drivers.acquisition import Gap
from stemflex.drivers.record_batch import RecordRun

if TYPE_CHECKING:  # imported where they are made, in _start
    from stemflex.daemon.log.writer import LogWriter
    from stemflex.daemon.pipeline.core import Pipeline
    from stemflex.drivers.acquisition import Acquisition, ChunkItem, Source

log = logging.getLogger(__name__)

PLOTS_CSV_NAME = "plots.csv"
LOOP_POLL_S = 0.02  # longest a command waits for the loop while no record arrives


@dataclass
class _Pending:
    """A control command waiting for the loop thread."""

    request: dict[str, Any]
    done: threading.Event = field(default_factory=threading.Event)
    result: dict[str, Any] | None = None
    error: str | None = None


class Service:
    """`stemflex run`: build with the effective settings, then ``run()`` until SIGTERM/SIGINT or ``stop()``.

    ``sources``: ready-made ``Source`` objects instead of the configured devices (real-time replay
    plugs a recorded session in this way). ``plan``: a plot plan to step through with `plot next`.
    ``live`` and ``screens``: the hub the loop hands its outputs to and the function that starts the
    screens reading it (the web page, Foxglove: ``stemflex.daemon.web.screens.start_screens``),
    given by `stemflex run` when the settings ask for them; the loop only appends to the hub.
    """

    def __init__(
        self,
        settings: Settings,
        *,
        plan: PlotPlan | None = None,
        sources: Sequence[Source] | None = None,
        notifier: Notifier | None = None,
        config_file: Path | None = None,
        live: LiveOutputs | None = None,
        screens: Callable[[Service], list[Screen]] | None = None,
    ) -> None:
        self.settings = settings
        self.plan = plan
        self._given_sources = list(sources) if sources is not None else None
        self.notifier = notifier or Notifier()
        self.config_file = config_file
        self._stop = threading.Event()
        self._stop_reason = ""
        self._deadline: threading.Timer | None = None
        self._commands: queue.Queue[_Pending] = queue.Queue()
        self.state = "starting"
        self.stats = LoopStats(started_mono=time.monotonic())  # what `status` reads of the loop
        self._records_at_tick: dict[str, int] = {}
        self._last_record_mono = 0.0
        self._run = RecordRun()  # logged records not processed yet
        self._last_tick_mono = 0.0
        self._last_loop_mono = time.monotonic()
        self._disk_warned = False
        self._writer_warned = False
        self.recovered: list[dict[str, Any]] = []
        self._data_lock: DataDirLock | None = None
        self.pipeline_errors = 0
        self.acquisition: Acquisition | None = None
        self.writer: LogWriter | None = None
        self.pipeline: Pipeline | None = None
        self.sink: LiveSink | None = None
        self.control: ControlServer | None = None
        self.live = live  # LiveHub: what the screens (web page, Foxglove) are handed
        self._start_screens = screens
        self.screens: list[Screen] = []
        self.commands = PlotCommands(
            plan, self._open_plot_id, self._feed_control, self._calibrate,
            defaults=settings.processing.plots, device_problem=lambda: self.device_state()[1],
        )  # fmt: skip

    # -- public -------------------------------------------------------------------------------
    def stop(self, reason: str = "stop requested") -> None:
        """Ask the loop to end (thread-safe, also from a signal handler).

        From here the stop has ``service.stop_timeout_s``: a loop that hangs (and so never gets to
        its orderly shutdown) is ended by a timer with exit status 1, long before systemd's SIGKILL.
        """
        self._stop_reason = self._stop_reason or reason
        if not self._stop.is_set():
            self._arm_deadline()
        self._stop.set()

    def _arm_deadline(self) -> threading.Timer:
        """The stop's timer (started once): ``service.stop_timeout_s`` from now, exit status 1."""
        if self._deadline is None:
            self._deadline = threading.Timer(self.settings.service.stop_timeout_s, _stop_took_too_long)
            self._deadline.daemon = True
            self._deadline.start()
        return self._deadline

    def run(self) -> int:
        """Start everything, loop until asked to stop, shut down in order. Returns the exit status."""
        self._install_signals()
        try:
            self._start()
        except BaseException:
            self.notifier.stopping("start failed")
            self._shutdown()
            raise
        try:
            self._loop()
        finally:
            self._shutdown()
        return 0

    # -- start --------------------------------------------------------------------------------
    def _start(self) -> None:
        s = self.settings
        log.info("stemflex run: settings from %s", self.config_file or "defaults")
        log.info("effective settings: %s", s.to_json())
        s.data_dir.mkdir(parents=True, exist_ok=True)
        self._data_lock = DataDirLock(s.data_dir)  # before anything reads or repairs the folder
        if s.service.recover_on_start:
            recover_unfinished(s.data_dir, self.notifier, self._stop, self.recovered)
        plots = PlotsCsv(s.data_dir / PLOTS_CSV_NAME, extra_columns=self._plan_columns())
        if self.plan is not None:
            skip_done_plan_rows(self.plan, plots)
        rows = plots.keys()  # a measured id is not started again, unless as a re-measure
        self.commands.know_rows(plot_id for plot_id, _ in rows)
        self.writer, self._log_handler = open_writer(s)
        self.sink = LiveSink(self.writer, plots, self.live)
        from stemflex.daemon.pipeline.core import Pipeline

        self.pipeline = Pipeline(s, self.sink)
        self.pipeline.loads_bound_s = LIVE_LOADS_BOUND_S  # the loop never waits long for reference runs
        self.pipeline.loads_worker = start_loads_worker(s.data_dir)  # their runs: in a process of their own
        if self.plan is not None:  # the plan's next plots: their loads' nodes asked ahead too
            self.pipeline.upcoming = plan_upcoming(self.plan)
            self.pipeline.ask_ahead()
        from stemflex.drivers.acquisition import Acquisition

        given = self._given_sources
        self.acquisition = Acquisition(given if given is not None else s.sources).start()
        self._wait_for_devices(s.service.ready_wait_s)
        self.control = control_server(s, self._submit)
        self.control.start()
        if self._start_screens is not None:
            self.screens = self._start_screens(self)
        self.state = "running"
        self._last_record_mono = self.stats.ready_mono = time.monotonic()  # both stale clocks start here
        path = self.writer.current_path
        waiting = self.reopening()
        note = f"; waiting for {', '.join(waiting)}" if waiting else ""
        self.notifier.ready(f"recording to {path.name if path else '-'}; no plot open{note}")
        log.info("ready: recording to %s, control socket %s", path, s.control.socket_path)

    def _wait_for_devices(self, wait_s: float) -> None:
        """READY means the devices are open: wait for them a little (a missing one is reopened later)."""
        deadline = time.monotonic() + wait_s
        while self.reopening() and time.monotonic() < deadline and not self._stop.is_set():
            time.sleep(0.02)
        missing = self.reopening()
        if missing:
            log.warning("not open after %.1f s (ready anyway, reopening): %s", wait_s, ", ".join(missing))

    def _plan_columns(self) -> list[str]:
        return list(self.plan.extra_columns) if self.plan is not None else []

    def _install_signals(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda signum, _frame: self.stop(signal.Signals(signum).name))

    # -- loop ---------------------------------------------------------------------------------
    def _loop(self) -> None:
        acquisition = self.acquisition
        assert acquisition is not None  # opened at start, before the loop
        commands = self._commands
        run = self._run
        while not self._stop.is_set():
            item = acquisition.get_chunk(run.wait_s(time.monotonic(), LOOP_POLL_S))
            while item is not None:  # everything that has queued up, without waiting for more
                self._take(item)
                item = None if run.full() else acquisition.get_chunk(0)
            now = time.monotonic()
            if run.due(now):
                self._process()
            if not commands.empty():
                # a command is stamped when it runs: every record queued before it (stamped earlier,
                # left in the queue when the run filled up on a busy machine) is processed first;
                # only those (a device faster than the loop would never let the queue run empty)
                queued = acquisition.backlog
                item = acquisition.get_chunk(0)
                while item is not None:
                    self._take(item)
                    queued -= len(item[1]) if type(item) is tuple else 0
                    if run.full():
                        self._process()
                    item = acquisition.get_chunk(0) if queued > 0 else None
                self._process()
                self._run_commands()
            self._last_loop_mono = now
            if now - self._last_tick_mono >= self._tick_interval_s():
                self._tick(now)

    def _take(self, item: ChunkItem) -> None:
        """One acquisition item: a chunk's raw records are logged at once (one writer call) and join
        the run to process; a gap is logged and processed in its place (after the records before it)."""
        assert self.writer is not None  # made at start, before any input
        if type(item) is tuple:
            source_name, records = item
            self.writer.write_raw_batch(source_name, records)
            self._last_record_mono = time.monotonic()
            self._run.extend(source_name, records, self._last_record_mono)
            self.stats.records[source_name] = self.stats.records.get(source_name, 0) + len(records)
        else:
            self._process()
            self._on_gap(item)  # type: ignore[arg-type]

    def _process(self) -> None:
        """The pipeline processes the logged records of the run as one batch."""
        batch = self._run.take()
        if batch is None:
            return
        assert self.pipeline is not None  # made at start, before any input
        try:
            self.pipeline.on_raw_batch(batch)
        except Exception:
            self._pipeline_failed(batch.names[0])

    def _pipeline_failed(self, what: str) -> None:
        """A pipeline bug on one input: counted and logged (the input is in the log), never fatal."""
        self.pipeline_errors += 1  # repeats are summarised by the logging set-up (log_limit)
        log.exception("pipeline failed on an input of %s (%d so far)", what, self.pipeline_errors)

    def _on_gap(self, gap: Gap) -> None:
        assert self.sink is not None and self.pipeline is not None  # made at start, before any input
        self.sink.emit(topics.GAP, gap.to_json(), gap.end_mono_ns)  # logged, and to the screens
        try:
            self.pipeline.on_gap(gap)
        except Exception:
            self._pipeline_failed(f"gap of {gap.source}")
        self.stats.gaps += 1
        took = (gap.end_mono_ns - gap.start_mono_ns) / 1e9
        log.warning("source %s: %s for %.2f s (%s)", gap.source, gap.reason, took, gap.detail)

    def reopening(self) -> list[str]:
        """Sources that are not connected now (their readers are retrying with backoff)."""
        if self.acquisition is None:
            return []
        return sorted(name for name, st in self.acquisition.status().items() if not st["connected"])

    def _tick_interval_s(self) -> float:
        interval = self.settings.service.status_interval_s
        wd = watchdog_interval_s()
        return min(interval, wd / 4) if wd else interval

    def _tick(self, now: float) -> None:
        """Rates, health, watchdog ping and STATUS line; pending CSV rows retried."""
        dt = now - self._last_tick_mono if self._last_tick_mono else 0.0
        if dt > 0:
            self.stats.rates = {
                name: (count - self._records_at_tick.get(name, 0)) / dt
                for name, count in self.stats.records.items()
            }
        self._records_at_tick = dict(self.stats.records)
        self._last_tick_mono = now
        if self.sink is not None and self.sink.rows_pending:
            self.sink.retry()
        was_healthy = self.stats.healthy
        self.stats.healthy, self.stats.health_reason = self._health(now)
        if was_healthy != self.stats.healthy:
            if self.stats.healthy:
                log.info("healthy again")
            else:
                log.warning("unhealthy (no watchdog ping while it lasts): %s", self.stats.health_reason)
        wd = watchdog_interval_s()
        ping = not is_hang(self.stats.healthy, self.stats.health_reason)
        if wd and ping and now - self.stats.last_watchdog_mono >= wd / 2 * 0.9:
            self.notifier.watchdog()
            self.stats.last_watchdog_mono = now
        self.notifier.status(self.status_line())
        log_limit.REPEATS.flush()  # summaries of repeated messages whose interval is over

    def _health(self, now: float) -> tuple[bool, str]:
        writer = self.writer
        assert writer is not None  # made at start, before the first tick
        if not writer.healthy and not self._writer_warned:
            self._writer_warned = True
            log.error("MCAP recording stopped: %s (acquisition and plots.csv go on)", writer.stop_reason)
        self._writer_warned = self._writer_warned and not writer.healthy
        return check_health(
            now,
            last_record_mono=self._last_record_mono,
            reopening=bool(self.reopening()),
            writer_stopped=not writer.healthy,
            writer_stop_reason=writer.stop_reason,
            writer_last_flush_mono=writer.last_flush_mono,
            stale_after_s=self.settings.service.stale_after_s,
            flush_interval_s=self.settings.recording.flush_interval_s,
        )

    # -- commands -----------------------------------------------------------------------------
    def _submit(self, request: dict[str, Any]) -> dict[str, Any]:
        """Called on a control-socket thread: hand the command to the loop and wait for its answer."""
        if request["cmd"] == "status":
            return self.status()
        if self.state != "running":
            raise ValueError(f"the daemon is {self.state}")
        pending = _Pending(request)
        self._commands.put(pending)
        wait_s = self.settings.control.command_wait_s
        if not pending.done.wait(wait_s):
            raise ValueError(f"the acquisition loop did not take the command within {wait_s:g} s")
        if pending.error is not None:
            raise ValueError(pending.error)
        return pending.result or {}

    def _run_commands(self) -> None:
        for pending in self._queued_commands():
            try:
                pending.result = self.commands.handle(pending.request)
            except (ValueError, ControlEventError) as exc:
                pending.error = str(exc)
            except Exception as exc:
                log.exception("command %s failed", pending.request.get("cmd"))
                pending.error = f"internal error: {type(exc).__name__}: {exc}"
            finally:
                pending.done.set()

    def _queued_commands(self) -> Iterator[_Pending]:
        """The commands waiting now, taken off the queue one by one without blocking."""
        while True:
            try:
                yield self._commands.get_nowait()
            except queue.Empty:
                return

    def _open_plot_id(self) -> str | None:
        assert self.pipeline is not None  # made at start, before any command
        return self.pipeline.open_plot_id

    def _calibrate(self, known_mass_g: float) -> dict[str, Any]:
        """The load cell's span from a known weight (daemon/service/calibrate_command.py)."""
        from stemflex.daemon.service.calibrate_command import run_calibration

        return run_calibration(
            known_mass_g, self.pipeline, self.acquisition, self._feed_control, self._open_plot_id
        )

    def _feed_control(self, event: ControlEvent) -> None:
        """Record the event to /control first, then give it to the pipeline."""
        assert self.sink is not None and self.pipeline is not None  # made at start, before any command
        self.sink.emit(topics.CONTROL, event.to_dict(), event.t_mono_ns)  # logged, and to the screens
        self.pipeline.on_control(event)
        log.info("control: %s", event.to_json())

    def device_state(self) -> tuple[bool, str]:
        """(device_ok, what to check): every source open and sending (``health.device_check``)."""
        if self.acquisition is None:
            return False, "the devices are not open yet"
        try:
            sources = self.acquisition.status()
        except Exception as exc:  # a snapshot taken mid-update must not break `status`
            return False, f"device status unknown: {exc}"
        where = {
            src.name: str(getattr(src, "port", None) or getattr(src, "channel", None) or "")
            for src in (self._given_sources or self.settings.sources)
        }
        # a device that has sent nothing is stale from READY, as the watchdog's verdict counts it (not
        # from the service's start: its devices' opening would make the status line say UNHEALTHY
        # while the watchdog still pings)
        since = self.stats.ready_mono if self.stats.ready_mono is not None else self.stats.started_mono
        return device_check(time.monotonic(), sources, self.settings.service.stale_after_s, since, where)

    # -- status -------------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """What `stemflex status` shows (JSON-able; ``status_report.service_status``)."""
        return service_status(self)

    def status_line(self) -> str:
        """The one-line STATUS= text (see ``health.status_line``)."""
        return status_line(self.status())

    # -- shutdown -----------------------------------------------------------------------------
    def _shutdown(self) -> None:
        """End the open plot as interrupted, close devices, finish the MCAP file, complete the CSV."""
        previous = self.state
        self.state = "stopping"
        self.notifier.stopping(f"stopping: {self._stop_reason or 'exit'}")
        deadline = self._arm_deadline()
        try:
            for screen in self.screens:
                screen.close()
            if self.control is not None:
                self.control.close()
            self._fail_pending_commands()
            if self.acquisition is not None:
                with contextlib.suppress(Exception):
                    self.acquisition.close()
                if previous == "running":
                    self._drain_acquisition()
            if self.pipeline is not None and previous == "running":
                finish_open_plot(self.commands, self.pipeline)
            if self.pipeline is not None and self.pipeline.loads_worker is not None:
                close_loads_worker(self.pipeline.loads_worker)
            if self.sink is not None:
                retry_pending_rows(self.sink)
            if self.writer is not None:
                close_writer(self.writer, self._log_handler)
        finally:
            if self._data_lock is not None:
                self._data_lock.release()
            deadline.cancel()
            self.state = "stopped"
            log.info("stopped (%s)", self._stop_reason or "exit")

    def _drain_acquisition(self) -> None:
        """Records already read when the stop came are logged and processed too: none is lost."""
        assert self.acquisition is not None  # only called once it is open
        drained = 0
        while (item := self.acquisition.get_chunk(0)) is not None:
            self._take(item)
            drained += len(item[1]) if type(item) is tuple else 0
        self._process()
        if drained:
            log.info("processed %d records read before the stop", drained)

    def _fail_pending_commands(self) -> None:
        for pending in self._queued_commands():
            pending.error = "the daemon is stopping"
            pending.done.set()


def _stop_took_too_long() -> None:
    log.critical("orderly stop took too long: exiting now")
    logging.shutdown()
    os._exit(1)
