"""A plot with heads, stem masses or friction, solved within the live daemon's time bound.

Why: exact mode with loads needs reference runs the first time a geometry is met (seconds, tens of
seconds for a row of 8 close stems: docs/hifi.md). The live loop must not stop for them: it logs the
devices and pings the watchdog. Live, the runs happen in a worker process (`loads_worker`), asked
for a plot's nodes at its start (`loads_ahead`); the plot end reads the kept nodes and waits for the
missing ones. Where the correction across geometries (`loads_surrogate`: EI within 0.6 % of the
nodes' own runs) reaches every missing node, the plot end waits ``STAND_IN_WAIT_S`` for them and then
stands in (flag ``loads_approximate``); else it waits ``LIVE_LOADS_BOUND_S`` at most and stands in
where it then can. A correction still missing gives the plot no loaded
EI (flags ``solver_error`` and ``loads_pending``, the solver's message says so in the /result message
and the daemon's log; a replay of the log, which has no bound, applies it) and the solve goes on in a
background thread that only waits for the worker, so the next plots of that geometry find the nodes
kept. Without a worker (``worker`` None) the background thread runs the reference itself.
Replay and the CLI solve with no bound.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import TYPE_CHECKING, Any

from stemflex.daemon.pipeline.plot_record import LOADS_APPROXIMATE

if TYPE_CHECKING:
    from stemflex.config.processing import ProcessingSettings
    from stemflex.daemon.pipeline.loads_worker import RatioWorker
    from stemflex.daemon.pipeline.plot_result import PlotResult
    from stemflex.daemon.pipeline.tracker import FinishedPlot

log = logging.getLogger(__name__)

LIVE_LOADS_BOUND_S = 2.0  # reference runs a live plot end may start for, s (the watchdog pings every 5 s)
# where the correction across geometries stands in for every missing node: the worker's exact nodes
# are waited for this long only (s), within the plot end's 250 ms target
STAND_IN_WAIT_S = 0.15
_warming: set[str] = set()  # plot ids whose runs go on in the background
_lock = threading.Lock()


def pending(result: PlotResult) -> bool:
    """Whether the plot lacks its loaded EI only because its correction was not kept yet."""
    from stemflex.solver.loads_exact import PENDING_MARK

    return PENDING_MARK in (result.error or "")


def compute_bounded(
    plot: FinishedPlot, settings: ProcessingSettings, bound_s: float | None, worker: RatioWorker | None = None
) -> PlotResult:
    """``compute_plot_result`` that waits ``bound_s`` at most (wall clock) for the loads' reference
    runs (None: unbounded). With a ``worker``: the solve itself waits for the worker's nodes until
    ``bound_s`` after the plot end began (they were asked ahead at the plot's start). Without one:
    first with no run allowed (what is kept answers at once), then the unbounded solve in a
    background thread, waited for until the bound. Either way, past the bound the plot is pending
    and the background solve goes on, keeping its nodes.

    Why a thread and not only a deadline inside the runs: a reference run cannot be stopped once
    started, and on a busy machine one run of a row takes longer than the whole bound."""
    from stemflex.daemon.pipeline.plot_result import LOADS_PENDING, compute_plot_result

    if bound_s is None or (plot.loads.none and not plot.fits_friction(settings.plots.bar_friction_fit)):
        return compute_plot_result(plot, settings)
    from stemflex.solver.loads_exact import fetching, time_bound

    started = time.monotonic()
    fetch = None if worker is None else worker.fetch
    quick = _stood_in_quickly(plot, settings, bound_s, worker)
    if quick is not None:
        return _logged(quick, plot)
    with time_bound(bound_s if worker is not None else 0.0), fetching(fetch):
        result = compute_plot_result(plot, settings)
    if not pending(result):
        return result
    done = _warm(plot, settings, worker)
    left = max(bound_s - (time.monotonic() - started), 0.0)  # the bound is the plot end's, in all
    if worker is None and done is not None and done.wait(left) and done.result is not None:
        return done.result
    approximate = _approximate(plot, settings, fetch)
    if approximate is not None:
        return _logged(approximate, plot)
    result.flag(LOADS_PENDING)  # the row says why it has no EI (the error is in /result only)
    log.warning("plot %s: no loaded EI live (%s); its reference runs go on in the background",
                plot.plot_id, result.error)  # fmt: skip
    return result


class _Solve(threading.Event):
    """Set when the background solve of one plot has ended; ``result`` None if it failed."""

    result: PlotResult | None = None


def _stood_in_quickly(
    plot: FinishedPlot, settings: ProcessingSettings, bound_s: float, worker: RatioWorker | None
) -> PlotResult | None:
    """Where the correction across geometries reaches every node not kept: the exact result if the
    worker has them within STAND_IN_WAIT_S (or the bound, if shorter), else the stand-in's (flagged
    ``loads_approximate``) at once, the nodes' runs going on. None where a node is beyond its reach
    (the plot end then waits its bound as before) or the settings do not want it. Why not wait the
    whole bound: the stand-in is within 0.6 % of the nodes' own runs, and 2 s at every new
    geometry's plot end is what the operator waits for otherwise."""
    from stemflex.daemon.pipeline.plot_result import compute_plot_result
    from stemflex.solver.loads_exact import fetching, time_bound

    probe = _approximate(plot, settings, None if worker is None else worker.fetch)
    if probe is None or LOADS_APPROXIMATE not in probe.flags:
        return probe  # beyond its reach (None), or every node kept: the exact result
    wait_s = min(STAND_IN_WAIT_S, bound_s)
    if worker is not None and wait_s > 0.0:  # asked of the worker (urgent): a short wait for the exact
        with time_bound(wait_s), fetching(worker.fetch):
            exact = compute_plot_result(plot, settings)
        if not pending(exact):
            return exact
    _warm(plot, settings, worker)
    return probe


def _approximate(plot: FinishedPlot, settings: ProcessingSettings, fetch: Any) -> PlotResult | None:
    """The plot solved with its missing nodes stood in for by the correction across geometries
    (`loads_surrogate`), flagged ``loads_approximate`` (none missing: the exact result, unflagged);
    None where one of them is beyond its reach or the settings do not want it
    (``solver.loads_approximate_live``). Nothing waits: the kept nodes are read, the missing ones
    are asked of the worker (urgent) or left to the background solve."""
    from stemflex.daemon.pipeline.plot_result import compute_plot_result
    from stemflex.solver.loads_exact import approximating, fetching, time_bound

    if not settings.solver.loads_approximate_live:
        return None
    with time_bound(0.0), fetching(fetch), approximating() as stood_in:
        result = compute_plot_result(plot, settings)
    if pending(result):
        return None
    if not stood_in:
        return result  # every node it read was kept: exact mode's own result
    result.flag(LOADS_APPROXIMATE)
    return result


def _logged(result: PlotResult, plot: FinishedPlot) -> PlotResult:
    """``result``, its stand-in logged where it has one."""
    if LOADS_APPROXIMATE in result.flags:
        log.info("plot %s: EI live with nodes of the loads' correction stood in for across geometries "
                 "(a replay computes them)", plot.plot_id)  # fmt: skip
    return result


def _warm(
    plot: FinishedPlot, settings: ProcessingSettings, worker: RatioWorker | None = None
) -> _Solve | None:
    """The solve with no bound, in a daemon thread: it keeps the reference runs it makes (or waits
    for the ``worker``'s). None when that plot's solve runs already (a remeasured id)."""
    from stemflex.daemon.pipeline.plot_result import compute_plot_result
    from stemflex.solver.loads_exact import fetching

    with _lock:
        if plot.plot_id in _warming:
            return None
        _warming.add(plot.plot_id)
    done = _Solve()

    def run() -> None:
        try:
            with fetching(None if worker is None else worker.fetch):  # a new thread: no bound
                done.result = compute_plot_result(plot, settings)
            log.info("loads' correction of plot %s computed: the next plots of its geometry use it",
                     plot.plot_id)  # fmt: skip
        except Exception as exc:  # a background warm-up never takes the daemon down
            log.warning("loads' correction of plot %s failed in the background: %s", plot.plot_id, exc)
        finally:
            with _lock:
                _warming.discard(plot.plot_id)
            done.set()

    threading.Thread(target=run, name=f"loads-{plot.plot_id}", daemon=True).start()
    return done
