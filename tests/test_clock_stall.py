"""A starved host: the device prints at its steady rate, but reception stalls for 2.4 s (SD-card
writes, CPU load) and the stalled lines arrive in a burst. The real SignalChain (SOCEM lines) and the
real Pipeline must give the samples their device times (no hole in the aligned times, no
``dropout``), while a real dropout (the device sends nothing for 0.5 s) is still flagged.

Every expected value comes from the device times the test generates, not from the code under test.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
from plot_sessions import MONO0_NS, Session
from stemflex.config.processing import ProcessingSettings, SolverSettings
from stemflex.config.settings import Settings
from stemflex.config.sources import CalibrationSettings, socem_settings
from stemflex.daemon.log import topics
from stemflex.daemon.log.writer import LogWriter
from stemflex.daemon.pipeline.core import Pipeline
from stemflex.daemon.pipeline.sink import LogSink
from stemflex.daemon.pipeline.tracker import FinishedPlot
from stemflex.daemon.results.memory_sink import MemorySink
from stemflex.daemon.results.stored import plot_samples
from stemflex.drivers.chain import SignalChain
from stemflex.drivers.clock import ClockAlignment
from stemflex.drivers.record_batch import RecordBatch
from stemflex.drivers.records import RawRecord
from stemflex.solver.curve import force_curve

STALL_S = 2.4  # reception stall, s (the recorded case: up to 2.39 s)
BURST_S = 20e-6  # the stalled lines then arrive 20 us apart
LATENCY_FLOOR_S = 0.0005  # USB + read: >= 0.5 ms
LATENCY_MEAN_S = 0.001  # plus exponential scheduling jitter
# How far the aligned times may stray from the device's: the latency floor (which no estimate can
# see) plus the spread of the window minima of 400 lines a second around it (well under 1 ms), plus
# the 1 ms resolution of the device's elapsed-ms stamp.
ALIGN_TOL_S = 0.003


def _stalled(session: Session, stalls: list[float], seed: int) -> None:
    """Give every record a latency >= LATENCY_FLOOR_S (arrivals in order), then hold back the ones
    that arrive in each stall [t, t + STALL_S) of the session (s) until its end, in a burst."""
    rng = np.random.default_rng(seed)
    raw = [i for i, (kind, _) in enumerate(session.items) if kind == "raw"]
    mono = np.array([session.items[i][1].host_mono_ns for i in raw], np.int64)
    arrive = mono + np.round((LATENCY_FLOOR_S + rng.exponential(LATENCY_MEAN_S, mono.size)) * 1e9)
    arrive = np.maximum.accumulate(arrive.astype(np.int64))
    for t0 in stalls:
        a, b = MONO0_NS + round(t0 * 1e9), MONO0_NS + round((t0 + STALL_S) * 1e9)
        held = np.flatnonzero((arrive >= a) & (arrive < b))
        arrive[held] = b + np.round(np.arange(held.size) * BURST_S * 1e9).astype(np.int64)
        arrive = np.maximum.accumulate(arrive)
    for i, host in zip(raw, arrive.tolist(), strict=True):
        rec: RawRecord = session.items[i][1]
        wall = rec.host_wall_ns + host - rec.host_mono_ns
        session.items[i] = ("raw", dataclasses.replace(rec, host_mono_ns=host, host_wall_ns=wall))
    # fed in arrival order: a held line comes after the events that arrived before it
    session.items.sort(key=lambda item: item[1].host_mono_ns if item[0] == "raw" else item[1].t_mono_ns)


def _session() -> tuple[Session, list[float]]:
    """Four plots of 7 stems at 30 mm/s (about 8 s each): a stall before the fit has two windows,
    one mid-session (the fit full), two stalls 0.3 s apart, and a real 0.5 s dropout."""
    s = Session(speed_mm_s=30.0, sigma_n=0.02, seed=5)
    curve = force_curve(180.0, 165.0, 24.9, 7, 63000.0)
    geometry = {"length_mm": 180.0, "height_mm": 165.0, "spacing_mm": 24.9}
    stalls: list[float] = []
    s.still(0.3)
    for plot_id, still_before, stall_at, drop in (
        ("early", 0.0, [0.9], None),  # window 0 done, window 1 wholly in the stall
        ("mid", 32.0, [3.0], None),
        ("twice", 2.0, [1.5, 1.5 + STALL_S + 0.3], None),
        ("dropout", 2.0, [], (3.0, 3.5)),
    ):
        s.still(still_before)
        start = s.t_s
        stalls += [start + t for t in stall_at]
        s.plot(plot_id, curve, overrides=geometry, drop_s=drop)
        s.still(1.5)
    return s, stalls


def _run(session: Session) -> MemorySink:
    """``Session.run`` with the raw records between two events given as one batch (the daemon's
    batch path: the same outputs, a tenth of the time)."""
    chain = SignalChain([socem_settings("/dev/null")], CalibrationSettings())
    sink = MemorySink(keep_samples=False)
    pipeline = Pipeline(ProcessingSettings(solver=SolverSettings(model="prbm")), sink, chain=chain)
    for is_raw, run in itertools.groupby(session.items, key=lambda item: item[0] == "raw"):
        if is_raw:
            pipeline.on_raw_batch(RecordBatch.from_records([("socem", rec) for _, rec in run]))
        else:
            for _, event in run:
                pipeline.on_control(event)
    pipeline.finish(MONO0_NS + round((session.t_s + 10.0) * 1e9))
    return sink


def test_a_reception_stall_keeps_the_device_times_and_is_no_dropout() -> None:
    session, stalls = _session()
    _stalled(session, stalls, seed=1)
    sink = _run(session)
    rows = {r["plot_id"]: r for r in sink.rows}
    assert list(rows) == ["early", "mid", "twice", "dropout"]
    for plot_id in ("early", "mid", "twice"):
        assert "dropout" not in rows[plot_id]["flags"].split(";"), (plot_id, rows[plot_id]["flags"])
    assert "dropout" in rows["dropout"]["flags"].split(";")


def test_aligned_times_follow_the_device_clock_through_stalls() -> None:
    """The alignment alone, over the same arrivals: each aligned time is the sample's device time
    (plus the constant host - device offset) within ALIGN_TOL_S, so no gap exceeds the device's
    own step plus that tolerance."""
    session, stalls = _session()
    _stalled(session, stalls, seed=2)
    lines = [rec for kind, rec in session.items if kind == "raw"]
    host = np.array([r.host_mono_ns for r in lines], np.int64) / 1e9
    device = np.array([int(r.data.rsplit(b"|", 1)[1]) for r in lines], float) / 1000.0  # elapsed ms
    sampled = MONO0_NS / 1e9 + device  # the generated device clock is the host's, from MONO0
    clk = ClockAlignment()
    aligned = np.concatenate([clk.align_many(device[a:a + 997], host[a:a + 997])
                              for a in range(0, device.size, 997)])  # fmt: skip
    settled = device >= 1.0  # the first window: only its own running minimum is known
    err = aligned[settled] - sampled[settled]
    assert np.all(err >= -ALIGN_TOL_S) and np.all(err <= ALIGN_TOL_S), (err.min(), err.max())
    step = np.diff(device)
    dropout = np.flatnonzero(step > 0.1)
    assert dropout.size == 1 and abs(step[dropout[0]] - 0.5) < 0.004  # the only hole the device made
    gaps = np.diff(aligned)
    ok = np.ones(gaps.size, bool)
    ok[dropout[0]] = False
    ok &= settled[1:]
    assert float(np.max(gaps[ok] - step[ok])) <= ALIGN_TOL_S
    assert clk.stalled_windows >= 1 + 1 + 2  # each stall holds at least one whole window
    # the same records cut differently give the same times (replay is exact)
    again = ClockAlignment()
    one_by_one = np.array([again.align(d, h) for d, h in zip(device[:6000], host[:6000], strict=True)])
    assert np.array_equal(one_by_one, aligned[:6000])


def test_a_plots_stored_samples_are_the_ones_the_pipeline_gave_it(tmp_path: Path) -> None:
    """A stall that holds the plot's start: lines sampled before the start arrive after it, so the
    pipeline (which goes by arrival) gives them to the plot although their aligned times lie before
    its start stamp. The log's per-plot samples (the web trace, export) must be the same ones."""
    s = Session(speed_mm_s=60.0, sigma_n=0.02, seed=7)
    curve = force_curve(180.0, 165.0, 24.9, 7, 63000.0)
    s.still(3.0)
    stall = s.t_s - 1.0  # the start event (not stalled: the operator's command) falls in the stall
    s.plot("held", curve, overrides={"length_mm": 180.0, "height_mm": 165.0, "spacing_mm": 24.9})
    s.still(1.0)
    _stalled(s, [stall], seed=3)
    settings = Settings.model_validate({"data_dir": str(tmp_path), "solver": {"model": "prbm"}})
    writer = LogWriter(settings.recording, tmp_path, {}, flusher=False)
    pipeline = Pipeline(settings, LogSink(writer, None), chain=SignalChain([socem_settings("/dev/null")],
                                                                           CalibrationSettings()))
    given: list[FinishedPlot] = []
    start_ns, arrived_in_plot = 0, []
    inside = False
    for kind, item in s.items:
        if kind == "raw":
            writer.write_raw("socem", item)
            pipeline.on_raw("socem", item)
            if inside:
                arrived_in_plot.append(int(item.data.rsplit(b"|", 1)[1]))
        else:
            writer.write_json(topics.CONTROL, item.to_dict(), item.t_mono_ns)
            pipeline.on_control(item)
            inside = item.kind == "plot_start"
            if inside:
                start_ns = item.t_mono_ns
            elif pipeline.last_result is not None:
                given.append(pipeline.last_result.plot)
    pipeline.finish(MONO0_NS + round((s.t_s + 1.0) * 1e9))
    writer.close()
    (plot,) = given
    device = np.array(arrived_in_plot, float) / 1000.0  # elapsed ms of the lines that arrived in it
    before_start = int(np.sum(MONO0_NS / 1e9 + device < start_ns / 1e9 - ALIGN_TOL_S))
    assert before_start >= 0.9 * s.rate_hz  # about 1 s of lines sampled before the start stamp

    stored = plot_samples(writer.files, "held")
    assert stored.force_n.size == device.size == plot.force_n.size
    assert np.array_equal(stored.t_mono_s, plot.force_t_s) and np.array_equal(stored.force_n, plot.force_n)
    assert np.all(np.abs(stored.t_mono_s - (MONO0_NS / 1e9 + device)) <= ALIGN_TOL_S)
