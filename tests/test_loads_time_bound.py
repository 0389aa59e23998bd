"""`loads_exact.time_bound`: the live daemon's bound on the loads' reference runs.

A bound of 0 s with nothing kept refuses to start a run (CorrectionPending, which is a SolverError and
a ValueError, so every caller that handles a solver's error handles it); no bound gives the value,
checked against the two reference runs made here directly; once kept, the bound does not matter.
A lone stem at 8 segments: each run takes a fraction of a second.

`loads_bound.compute_bounded`, the live plot end, on a lone stem drawn by the reference: with nothing
kept and a bound of 0 s the plot is pending at once (`solver_error`, `loads_pending`); once its
background solve has kept the runs, the same plot end gives exactly the unbounded (replay) result,
within 2 % of the drawn EI; cold with a bound long enough, the background solve's own result.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from stemflex.config.processing import ProcessingSettings
from stemflex.daemon.pipeline.loads_bound import compute_bounded
from stemflex.daemon.pipeline.plot_result import LOADS_APPROXIMATE, LOADS_PENDING, compute_plot_result
from stemflex.daemon.pipeline.tracker import FinishedPlot, PlotGeometry
from stemflex.solver import loads_exact
from stemflex.solver.errors import SolverError
from stemflex.solver.hifi_row import run_row, simulate_row
from stemflex.solver.loads import StemLoads
from stemflex.solver.loads_exact import CorrectionPending, direct_correction, time_bound

# a lone stem (s/l 1), h/l 0.7; loads no other test keeps (the key is rounded to 1e-6)
H, S, T, SEGMENTS = 0.7, 1.0, 1, 8
W, Q, MU = 0.412347, 0.123457, 0.171717
# the live plot end without the fit across geometries standing in: a node past the bound is pending
NO_STAND_IN = ProcessingSettings.model_validate({"solver": {"loads_approximate_live": False}})


def test_bound_refuses_then_no_bound_computes_then_the_kept_value_ignores_the_bound() -> None:
    loads_exact.forget_kept()
    before = loads_exact.runs_made()
    with time_bound(0.0), pytest.raises(CorrectionPending) as refused:
        direct_correction(H, S, T, W, Q, MU, SEGMENTS)
    assert isinstance(refused.value, SolverError) and isinstance(refused.value, ValueError)
    assert "a replay of the log applies it" in str(refused.value)
    assert loads_exact.runs_made() == before  # refused before any reference run started

    got = direct_correction(H, S, T, W, Q, MU, SEGMENTS)  # no bound: the value
    bare = run_row(H, S, T, segments=SEGMENTS, first_only=True)
    loaded = run_row(H, S, T, segments=SEGMENTS, first_only=True, head=W, stem_weight=Q, bar_friction=MU)
    assert got.fx_ratio == float(loaded.peak_fx[0]) / float(bare.peak_fx[0])
    assert got.f_ratio == float(loaded.peak_f[0]) / float(bare.peak_f[0])
    assert got.fx_ratio != 1.0

    runs = loads_exact.runs_made()
    with time_bound(0.0):  # kept: no run, the same value
        assert direct_correction(H, S, T, W, Q, MU, SEGMENTS) == got
    assert loads_exact.runs_made() == runs


def test_a_bound_left_behind_does_not_bound_what_follows() -> None:
    loads_exact.forget_kept()
    with pytest.raises(CorrectionPending), time_bound(0.0):
        direct_correction(H, S, T, W, Q, MU, SEGMENTS)
    assert direct_correction(H, S, T, W, Q, MU, SEGMENTS).fx_ratio > 0.0  # the block's end reset it


def _lone_stem_plot(segments: int = 12) -> FinishedPlot:
    """A lone wheat-like stem (l 800 mm, h 560 mm, EI 35,000 N*mm^2, head 2 g, stem 1 g, mu 0.2)
    drawn by the reference, as a finished plot with those loads declared."""
    loads = StemLoads(head_mass_g=2.0, stem_mass_g=1.0, bar_friction=0.2)
    sim = simulate_row(800.0, 560.0, 20.0, 1, 35_000.0, segments=segments, max_step_mm=8.0, loads=loads)
    x = np.append(np.asarray(sim.x_mm, float), float(sim.x_mm[-1]) + np.arange(1, 41) * 5.0)
    x = x + np.arange(x.size) * 1e-6  # strictly increasing through the slip
    fx = np.append(np.asarray(sim.fx_n, float), np.zeros(40))
    t = x / 200.0
    g = PlotGeometry(800.0, 560.0, 20.0, 1)
    return FinishedPlot("LONE", g, {}, 0, 0, 1, 1, "ended", t, fx, t, x, loads=loads)


def _wait_warm_done() -> None:
    deadline = time.monotonic() + 120.0  # a bound for a hung run, not a measured quantity
    while any(th.name.startswith("loads-") for th in threading.enumerate()):
        assert time.monotonic() < deadline, "the background solve did not end"
        time.sleep(0.05)


def test_the_live_plot_end_is_pending_past_the_bound_then_uses_what_the_background_kept() -> None:
    plot, settings = _lone_stem_plot(), NO_STAND_IN
    loads_exact.forget_kept()
    _wait_warm_done()
    pending = compute_bounded(plot, settings, 0.0)  # nothing kept, no wait: pending at once
    assert {"solver_error", LOADS_PENDING} <= set(pending.flags) and math.isnan(pending.ei_n_mm2)
    assert "a replay of the log applies it" in pending.error
    _wait_warm_done()
    kept = compute_bounded(plot, settings, 0.0)  # the background runs kept: the loaded EI, no wait
    unbounded = compute_plot_result(plot, settings)  # what a replay computes
    assert LOADS_PENDING not in kept.flags and "solver_error" not in kept.flags
    assert kept.ei_n_mm2 == unbounded.ei_n_mm2 and kept.flags == unbounded.flags
    assert abs(kept.ei_n_mm2 / 35_000.0 - 1.0) < 0.02, kept.ei_n_mm2
    loads_exact.forget_kept()  # cold again: a bound long enough gets the result of its thread
    waited = compute_bounded(plot, settings, 120.0)
    assert waited.ei_n_mm2 == unbounded.ei_n_mm2 and LOADS_PENDING not in waited.flags
    _wait_warm_done()
    loads_exact.forget_kept()  # cold, the default settings: the fit across geometries stands in
    approximate = compute_bounded(plot, ProcessingSettings(), 0.0)
    assert LOADS_APPROXIMATE in approximate.flags and LOADS_PENDING not in approximate.flags
    assert abs(approximate.ei_n_mm2 / unbounded.ei_n_mm2 - 1.0) < 0.0025  # its held-out C: 0.15 % at most
    _wait_warm_done()
