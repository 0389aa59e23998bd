"""The open plot solved ahead while the bar still travels (`daemon/pipeline/loads_prefetch.py`).

Shown: once the first stem has slipped, the live pipeline asks the worker process for the nodes its
end will read, so a plot end that may not wait at all (a live bound of 0 s) finds them kept and
gives the loaded EI a replay of the same records gives, to the bit; the same plot end without the
solve ahead is pending, or, with the correction across geometries standing in for the missing nodes
(`solver.loads_approximate_live`, the default), within 0.25 % of that EI, flagged loads_approximate.
The nodes the plot start asks for are put out of the way (a prior EI 8 times the stem's: none of its
nodes is one the end reads), so what the end finds kept is the solve ahead's.

The plot: a lone wheat-like stem the reference drew (l 800 mm, h 560 mm, EI 35,000 N*mm^2, head 2 g,
stem 1 g, bar friction 0.2, 12 segments: `test_loads_time_bound._lone_stem_plot`), as SOCEM lines at
400 Hz (0.01 in, 1 mN, 0.5 mN of noise) fed in the live loop's batches at the device's pace: a
second standing, the travel to the slip and 200 mm past it. Its nodes take fractions of a second.
"""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
from socem_device import Device, feed
from stemflex.config.processing import ProcessingSettings
from stemflex.config.sources import CalibrationSettings, socem_settings
from stemflex.daemon.log.control_events import ControlEvent
from stemflex.daemon.pipeline import plot_result
from stemflex.daemon.pipeline.core import Pipeline
from stemflex.daemon.pipeline.loads_ahead import EiPrior
from stemflex.daemon.pipeline.loads_prefetch import LoadsPrefetch
from stemflex.daemon.pipeline.loads_worker import RatioWorker
from stemflex.daemon.pipeline.plot_result import LOADS_APPROXIMATE, LOADS_PENDING
from stemflex.daemon.results.memory_sink import MemorySink
from stemflex.drivers.chain import SignalChain
from stemflex.drivers.records import RawRecord
from stemflex.solver import loads_exact
from stemflex.solver.loads import StemLoads
from test_loads_time_bound import _lone_stem_plot, _wait_warm_done

EI = 35_000.0
SPEED_MM_S = 200.0
HUNG_S = 120.0  # a bound for a hung wait, never a measured quantity
# the stand-in's EI against exact mode's own: the lone stem's held-out C error is 0.15 % at most at the
# checked loads (solver/data/loads_surrogate.json), and EI moves by less than C does here (w 0.36)
APPROXIMATE = 0.0025


@pytest.fixture(scope="module")
def records() -> tuple[dict[str, float | int], list[RawRecord], list[RawRecord]]:
    """The plot start's overrides, the stand before it and its travel's records."""
    plot = _lone_stem_plot()
    x = np.asarray(plot.position_mm, float)
    x = np.append(x, x[-1] + np.arange(1, 201, dtype=float))  # 200 mm past the slip, no force
    fx = np.append(np.asarray(plot.force_n, float), np.zeros(200))
    t = x / SPEED_MM_S
    travel = np.interp(np.arange(0.0, t[-1], 1.0 / 400.0), t, x)
    device = Device(seed=7)
    stand = device.still(1.0)
    moving = device.records(travel, np.interp(travel, x, fx))
    g, loads = plot.geometry, plot.loads
    overrides = {"length_mm": g.length_mm, "height_mm": g.height_mm, "spacing_mm": g.spacing_mm,
                 "beams": 1, "head_mass_g": loads.head_mass_g, "stem_mass_g": loads.stem_mass_g,
                 "bar_friction": loads.bar_friction}  # fmt: skip
    return overrides, stand, moving


def _pipeline(
    worker: RatioWorker | None, ahead: bool = True, approximate: bool = True
) -> tuple[Pipeline, MemorySink]:
    sink = MemorySink(keep_samples=False)
    chain = SignalChain([socem_settings("/dev/null")], CalibrationSettings())
    solver = {"loads_solve_ahead": ahead, "loads_approximate_live": approximate}
    processing = ProcessingSettings.model_validate({"solver": solver})
    pipeline = Pipeline(processing, sink, chain=chain)
    if worker is not None:  # live: the worker, a bound of 0 s (read what is kept, wait for nothing)
        pipeline.loads_worker, pipeline.loads_bound_s = worker, 0.0
        pipeline.ei_prior = EiPrior(8.0 * EI)
    return pipeline, sink


def _plot(pipeline: Pipeline, overrides: dict[str, float | int], stand: list[RawRecord],
          moving: list[RawRecord], real_time: bool) -> None:  # fmt: skip
    """The stand, the plot start, the travel; the plot left open."""
    feed(pipeline, stand, False)
    mono, wall = stand[-1].host_mono_ns + 1, stand[-1].host_wall_ns + 1
    pipeline.on_control(ControlEvent.plot_start("LONE", mono, wall, overrides))
    feed(pipeline, moving, real_time)


def _end(pipeline: Pipeline, sink: MemorySink, moving: list[RawRecord]) -> dict[str, str]:
    pipeline.on_control(ControlEvent.plot_end(moving[-1].host_mono_ns + 1, moving[-1].host_wall_ns + 1))
    return sink.rows[-1]


def test_the_plot_end_finds_kept_the_nodes_its_solve_ahead_asked_for(records) -> None:
    overrides, stand, moving = records
    loads_exact.forget_kept()
    _wait_warm_done()
    replay, replay_sink = _pipeline(None)  # no worker, no bound: what a replay of the log gives
    _plot(replay, overrides, stand, moving, False)
    replayed = _end(replay, replay_sink, moving)
    assert abs(float(replayed["ei_n_mm2"]) / EI - 1.0) < 0.02, replayed  # the reference's EI, the 2 %

    for ahead, approximate in ((False, False), (False, True), (True, True)):
        loads_exact.forget_kept()
        worker = RatioWorker().start()
        try:
            live, sink = _pipeline(worker, ahead, approximate)
            _plot(live, overrides, stand, moving, True)
            assert live.prefetch.wait_idle(HUNG_S), "the solve ahead did not end"
            assert (live.prefetch.solves > 0) == ahead
            row = _end(live, sink, moving)
        finally:
            worker.close()
        _wait_warm_done()
        if ahead:  # every node the end reads was kept: the replay's EI and flags, with no wait
            assert row["ei_n_mm2"] == replayed["ei_n_mm2"] and row["flags"] == replayed["flags"], row
        elif approximate:  # the missing nodes stood in for by the correction across geometries
            assert LOADS_APPROXIMATE in row["flags"].split(";"), row
            assert abs(float(row["ei_n_mm2"]) / float(replayed["ei_n_mm2"]) - 1.0) < APPROXIMATE, row
        else:
            assert row["ei_n_mm2"] == "" and LOADS_PENDING in row["flags"].split(";"), row
        print(f"solve ahead {ahead}, stand-in {approximate}: {live.prefetch.solves} solves, EI "
              f"{row['ei_n_mm2'] or 'pending'} "
              f"(replay {replayed['ei_n_mm2']}), worker {worker.counts}")  # fmt: skip
    loads_exact.forget_kept()


class _OpenPlot:
    """What `LoadsPrefetch.poll` reads of an open plot; ``finish`` gives its snapshot (itself)."""

    def __init__(self, plot_id: str, start_mono_ns: int) -> None:
        self.plot_id, self.start_mono_ns = plot_id, start_mono_ns
        self.loads = StemLoads(2.0, 1.0, 0.1)
        self.friction_fit = False
        self.force_samples = 100

    def finish(self, *_: object) -> _OpenPlot:
        return self


def test_a_plot_ended_while_its_solve_ahead_waits_does_not_hold_back_the_next_plots(monkeypatch) -> None:
    """The solve ahead of plot A still waits for the worker (its nodes are not done) when A ends and
    B starts: B's solve ahead starts all the same, and B's next one once B's own has ended; A is
    solved once at a time."""
    gates = {"A": threading.Event(), "B": threading.Event()}
    solving: list[str] = []

    def compute(snapshot: _OpenPlot, settings: object) -> object:  # stands for the solve's wait
        solving.append(snapshot.plot_id)
        assert gates[snapshot.plot_id].wait(HUNG_S)
        return SimpleNamespace(peaks=None, m=1)  # the peaks not all there: no second, fetching solve

    monkeypatch.setattr(plot_result, "compute_plot_result", compute)
    prefetch, settings = LoadsPrefetch(every_s=0.0), ProcessingSettings()
    a, b = _OpenPlot("A", 1), _OpenPlot("B", 2)
    try:
        prefetch.poll(a, settings, None, 0, 0)  # type: ignore[arg-type]
        a.force_samples += 1
        prefetch.poll(a, settings, None, 0, 0)  # type: ignore[arg-type]
        assert prefetch.solves == 1  # A's solve still runs
        prefetch.poll(b, settings, None, 0, 0)  # type: ignore[arg-type]
        assert prefetch.solves == 2
        gates["B"].set()
        deadline = time.monotonic() + HUNG_S
        while ("B", 2) in prefetch._running:
            assert time.monotonic() < deadline, "B's solve did not end"
            time.sleep(0.01)
        b.force_samples += 1
        prefetch.poll(b, settings, None, 0, 0)  # type: ignore[arg-type]
        assert prefetch.solves == 3 and not prefetch.wait_idle(0.0)  # A's still waits
    finally:
        gates["A"].set()
        gates["B"].set()
    assert prefetch.wait_idle(HUNG_S)
    assert sorted(solving) == ["A", "B", "B"]
