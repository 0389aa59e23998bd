"""The open plot's own solve, run ahead while the bar still travels, so its end finds its nodes kept.

Why: the nodes asked at a plot's start (`loads_ahead`) are guessed around a prior EI, over a wide
span, and a plot end waits for the ones it reads that are not done yet. Once the first stems have
slipped, the plot's peaks are on record, and with them the nodes its end will read: the grid's
corners around its own EI. So every PREFETCH_EVERY_S while a plot with loads is open, the plot as
far as it has come is solved in a background thread: first with no run (`loads_exact.collecting`)
to see whether the first m stems the end reads have slipped (before, a trace cut in the rise
would ask for nodes of a force it has not reached), then waiting only for the worker's nodes
(`loads_exact.fetching`, no bound). Its result is dropped; the nodes it asked for go to the worker
ahead of those asked at the start (a waiter's go first), and stay kept. Where the final peaks fall
in the same grid cells, the plot end reads them at once. Outputs do not depend on it: a ratio is
the same whoever asked for it first.

Not with the friction fitted to the trace (`plots.bar_friction_fit`): the fit's cycles run in the
daemon's process, which the loop must keep to itself.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import TYPE_CHECKING

from stemflex.daemon.pipeline.tracker import fits_friction

if TYPE_CHECKING:
    from stemflex.config.processing import ProcessingSettings
    from stemflex.daemon.pipeline.loads_worker import RatioWorker
    from stemflex.daemon.pipeline.tracker import FinishedPlot, OpenPlot

log = logging.getLogger(__name__)

PREFETCH_EVERY_S = 0.5  # the open plot is solved ahead this often at most (wall clock, s)


class LoadsPrefetch:
    """One background solve of each plot at a time; ``solves``: how many were started. A plot ended
    while its solve still waits for the worker's nodes does not hold back the next plot's (its nodes
    queue after the older plot's). Off with ``solver.loads_solve_ahead = false`` (a baseline to
    measure it against)."""

    def __init__(self, every_s: float = PREFETCH_EVERY_S) -> None:
        self.every_s = every_s
        self.solves = 0
        self._lock = threading.Lock()
        self._running: set[tuple[str, int]] = set()  # (plot id, start ns) of the solves running
        self._last_mono = -float("inf")
        self._last_samples: tuple[tuple[str, int], int] | None = None  # (plot, its samples) last solved

    def poll(
        self,
        plot: OpenPlot,
        settings: ProcessingSettings,
        worker: RatioWorker,
        end_mono_ns: int,
        end_wall_ns: int,
    ) -> None:
        """Start a solve of ``plot`` as it stands (its samples up to ``end_mono_ns``) when one is due:
        the plot has loads, no friction fit, new samples since the last, no solve runs, and the
        settings' ``solver.loads_solve_ahead``."""
        if not settings.solver.loads_solve_ahead or plot.loads.none:
            return
        if fits_friction(plot.friction_fit, settings.plots.bar_friction_fit):
            return
        now = time.monotonic()
        key = (plot.plot_id, plot.start_mono_ns)
        with self._lock:
            if key in self._running or now - self._last_mono < self.every_s:
                return
            if (key, plot.force_samples) == self._last_samples:
                return
            self._last_mono, self._last_samples = now, (key, plot.force_samples)
            self._running.add(key)
        snapshot = plot.finish(end_mono_ns, end_wall_ns, "idle")  # a copy: the plot goes on
        self.solves += 1
        threading.Thread(target=self._solve, args=(snapshot, settings, worker, key), daemon=True,
                         name=f"prefetch-{plot.plot_id}").start()  # fmt: skip

    def wait_idle(self, timeout_s: float) -> bool:
        """Until no solve runs (for a test or a benchmark); False if one still runs at the timeout."""
        deadline = time.monotonic() + timeout_s
        while self._running:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def _solve(
        self, snapshot: FinishedPlot, settings: ProcessingSettings, worker: RatioWorker, key: tuple[str, int]
    ) -> None:
        from stemflex.daemon.pipeline.plot_result import compute_plot_result
        from stemflex.solver.loads_exact import collecting, fetching

        try:
            with collecting():  # runs nothing: the stems read so far
                seen = compute_plot_result(snapshot, settings)
            if seen.peaks is None or len(seen.peaks) < max(seen.m or 1, 1):
                return  # the peaks the end will read are not all there: its nodes are not known yet
            with fetching(worker.fetch):  # a new thread: no bound, only the worker's nodes
                compute_plot_result(snapshot, settings)
        except Exception as exc:  # looking ahead never takes the daemon down
            log.debug("plot %s: its loads' nodes could not be asked ahead: %s", snapshot.plot_id, exc)
        finally:
            with self._lock:
                self._running.discard(key)
