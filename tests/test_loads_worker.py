"""The loads' reference runs in a worker process (`daemon/pipeline/loads_worker.py`), asked ahead of a
plot (`loads_ahead`) and waited for by the live plot end (`loads_bound`).

A real subprocess (spawn): its ratio is bit for bit the one this process computes itself from the
same two reference runs; a run longer than the hung bound gets the process killed and started again
(another pid) and its waiters a clear error, the next node computed as before; close stops it. The
live plot end with a worker: nothing kept and a bound of 0 s, the plot is pending at once and its
background solve, which only waits for the worker, keeps the nodes, after which the same plot end
gives exactly the result this process computes alone; the nodes asked at the plot start around a
prior 20 % off the stem's EI are every node that plot end needs (it asks the worker for none).
A lone stem at 8 or 12 segments: each run takes a fraction of a second.
"""

from __future__ import annotations

import math
import os
import threading
import time
from pathlib import Path

import pytest
from daemon_harness import pid_alive
from stemflex.config.processing import ProcessingSettings
from stemflex.daemon.pipeline.loads_ahead import nodes_for
from stemflex.daemon.pipeline.loads_bound import compute_bounded
from stemflex.daemon.pipeline.loads_worker import WORKER_NICE, RatioWorker, WorkerFailure
from stemflex.daemon.pipeline.plot_result import LOADS_PENDING, compute_plot_result
from stemflex.solver import loads_exact
from stemflex.solver.hifi_row import run_row
from stemflex.solver.loads_exact import CorrectionPending
from stemflex.solver.loads_store import RatioStore
from test_loads_time_bound import NO_STAND_IN, _lone_stem_plot, _wait_warm_done

LONE = (0.7, 1.0, 1, 0.412347, 0.123457, 0.171717, 8)  # a lone stem: a fraction of a second
SLOW = (0.75, 0.025, 3, 0.5, 0.2, 0.2, 8)  # 3 close stems: seconds (2.6 s of CPU measured)
HUNG_BOUND_S = 120.0  # waits for a run in these tests: a bound for a hung test, not a measured quantity


def _wait(what: str, done: object, timeout_s: float = HUNG_BOUND_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():  # type: ignore[operator]
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


def test_the_worker_process_computes_the_ratio_this_process_would(tmp_path: Path) -> None:
    loads_exact.forget_kept()
    worker = RatioWorker(RatioStore(tmp_path)).start()
    try:
        assert worker.pid is None  # no process before the first node
        with pytest.raises(CorrectionPending):  # not ready by a deadline already past: pending
            worker.fetch(LONE, time.monotonic())
        got = worker.fetch(LONE, None)  # the same node, still queued: waited for
        pid = worker.pid
        assert pid is not None and pid != os.getpid() and pid_alive(pid)
        # below this process's priority: the acquisition goes first (niceness tops out at 19)
        mine = os.getpriority(os.PRIO_PROCESS, os.getpid())
        assert os.getpriority(os.PRIO_PROCESS, pid) == min(mine + WORKER_NICE, 19)
        assert loads_exact.kept(LONE) == got and worker.counts["computed"] == 1
    finally:
        worker.close()
    assert worker.pid is None
    _wait("the worker process ends", lambda: not pid_alive(pid), 10.0)
    h, s, t, w, q, mu, n = LONE
    bare = run_row(h, s, t, segments=n, first_only=True)
    loaded = run_row(h, s, t, segments=n, first_only=True, head=w, stem_weight=q, bar_friction=mu)
    assert got.fx_ratio == float(loaded.peak_fx[0]) / float(bare.peak_fx[0])  # bit for bit
    assert got.f_ratio == float(loaded.peak_f[0]) / float(bare.peak_f[0])
    loads_exact.forget_kept()
    assert RatioStore(tmp_path).load() == 1 and loads_exact.kept(LONE) == got  # written on the way
    loads_exact.forget_kept()


def test_a_hung_run_kills_and_restarts_the_worker() -> None:
    loads_exact.forget_kept()
    worker = RatioWorker(hung_s=0.5).start()  # the slow node takes seconds: taken for hung
    try:
        with pytest.raises(WorkerFailure, match=r"took over 0\.5 s"):
            worker.fetch(SLOW, None)
        assert worker.counts["restarts"] == 1 and loads_exact.kept(SLOW) is None
        with pytest.raises(WorkerFailure):  # not tried again in this worker's life: no second hang
            worker.fetch(SLOW, None)
        assert worker.counts["restarts"] == 1
        worker.hung_s = HUNG_BOUND_S
        assert worker.fetch(LONE, None).fx_ratio > 0.0  # a new process computes the next node
        assert worker.pid is not None and pid_alive(worker.pid)
    finally:
        worker.close()
    loads_exact.forget_kept()


def test_the_live_plot_end_with_a_worker_is_pending_then_exactly_the_unbounded_result() -> None:
    plot, settings = _lone_stem_plot(), NO_STAND_IN
    loads_exact.forget_kept()
    alone = compute_plot_result(plot, settings)  # every run in this process: what a replay gives
    assert abs(alone.ei_n_mm2 / 35_000.0 - 1.0) < 0.02, alone.ei_n_mm2
    loads_exact.forget_kept()
    _wait_warm_done()
    worker = RatioWorker().start()
    try:
        started = time.monotonic()
        pending = compute_bounded(plot, settings, 0.0, worker)
        assert time.monotonic() - started < 5.0  # did not wait for the runs (seconds here)
        assert {"solver_error", LOADS_PENDING} <= set(pending.flags) and math.isnan(pending.ei_n_mm2)
        assert "a replay of the log applies it" in pending.error
        background = [th for th in threading.enumerate() if th.name == f"loads-{plot.plot_id}"]
        assert background  # the solve goes on, waiting for the worker
        _wait_warm_done()
        assert worker.counts["computed"] >= 2
        kept = compute_bounded(plot, settings, 0.0, worker)
        assert LOADS_PENDING not in kept.flags and "solver_error" not in kept.flags
        assert kept.ei_n_mm2 == alone.ei_n_mm2 and kept.flags == alone.flags
    finally:
        worker.close()
    loads_exact.forget_kept()


def test_nodes_asked_at_the_plot_start_are_all_its_end_needs() -> None:
    plot, settings = _lone_stem_plot(), ProcessingSettings()
    loads_exact.forget_kept()
    alone = compute_plot_result(plot, settings)
    used = loads_exact.kept_items()
    loads_exact.forget_kept()
    keys = nodes_for(settings, plot.geometry, plot.loads, 35_000.0 * 1.2)  # a prior 20 % off
    assert set(k for k, _ in used) <= set(keys)  # every node the plot end reads was asked for
    assert len(keys) == len(set(keys)) and all(loads_exact.kept(k) is None for k in keys)
    worker = RatioWorker().start()
    try:
        assert worker.prepare(keys) == len(keys) and worker.prepare(keys) == 0  # queued once
        _wait("the nodes asked ahead are computed", lambda: worker.waiting() == 0)
        computed = worker.counts["computed"]
        assert computed == len(keys)
        ended = compute_bounded(plot, settings, 0.0, worker)  # no wait, no node asked
        assert worker.counts["computed"] == computed
        assert ended.ei_n_mm2 == alone.ei_n_mm2 and ended.flags == alone.flags
    finally:
        worker.close()
    loads_exact.forget_kept()


def test_a_new_plots_nodes_replace_the_ones_asked_before_but_not_those_a_plot_end_waits_for() -> None:
    loads_exact.forget_kept()
    worker = RatioWorker(max_waiting=4)  # not started: the queue alone, no process
    first = [(0.7, 1.0, 1, 0.2 * i, 0.0, 0.1, 12) for i in range(3)]
    second = [(0.8, 1.0, 1, 0.2 * i, 0.0, 0.1, 12) for i in range(2)]
    assert worker.prepare(first) == 3 and worker.prepare(first) == 0
    with pytest.raises(CorrectionPending):  # a plot end's node: queued first, kept when a plot starts
        worker.fetch(SLOW, time.monotonic())
    assert worker.prepare(second, replace=True) == 2
    assert worker.counts["dropped"] == 3 and worker.waiting() == 3  # SLOW and the second plot's
    assert worker.prepare([(0.9, 1.0, 1, 0.2 * i, 0.0, 0.1, 12) for i in range(3)]) == 3
    assert worker.waiting() == 4 and worker.counts["dropped"] == 5  # bounded: the oldest ahead dropped
    worker.close()
