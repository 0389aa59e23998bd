"""Calibration pieces and clock alignment, on synthetic streams with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from stemflex.config.sources import CalibrationSettings, can_settings
from stemflex.drivers.calibration import ForceTare, PositionTracker, Unwrapper
from stemflex.drivers.chain import SignalChain
from stemflex.drivers.clock import ClockAlignment
from stemflex.drivers.emulators.can_frames import encoder_frame, force_frame
from stemflex.drivers.records import RawRecord, RecordKind, Rejection, Signal


def test_clock_offset_and_drift_are_estimated_from_least_delayed_records():
    rng = np.random.default_rng(0)
    drift, offset = 250e-6, 1234.5  # device clock 250 ppm slow; host = device * (1 + drift) + offset
    device = np.arange(0, 40.0, 0.002)
    latency = 0.0005 + rng.exponential(0.004, device.size)  # USB + scheduling: >= 0.5 ms, jittery
    host = np.maximum.accumulate(device * (1 + drift) + offset + latency)  # a FIFO: arrivals in order
    clk = ClockAlignment()
    aligned = np.array([clk.align(d, h) for d, h in zip(device, host, strict=True)])
    true_sample_time = device * (1 + drift) + offset
    assert clk.drift * 1e6 == pytest.approx(250.0, abs=5.0)
    late = device > 10.0  # after 10 windows the fit has settled
    err = aligned[late] - true_sample_time[late]
    # within the minimum latency (0.5 ms, which no estimate can see) plus 0.3 ms
    assert np.all(np.abs(err - 0.0005) < 0.0003)
    assert np.all(np.diff(aligned) >= 0) and np.all(aligned <= host)
    # the arrival times alone would be off by the latency jitter (4 ms mean): alignment is 10x better
    assert np.mean(np.abs(host[late] - true_sample_time[late])) > 10 * np.mean(np.abs(err - 0.0005))


def test_clock_restarts_on_a_device_reset():
    clk = ClockAlignment()
    for i in range(2000):
        clk.align(i * 0.001, 100.0 + i * 0.001)
    t = clk.align(0.0, 102.5)  # device restarted its clock ("s" command, reboot)
    assert clk.resets == 1 and t == pytest.approx(102.5)


def test_unwrapper_and_encoder_reset():
    u = Unwrapper(100.0)
    assert [u.unwrap(v) for v in (90.0, 99.0, 3.0, 10.0, 95.0)] == [90.0, 99.0, 103.0, 110.0, 95.0]
    p = PositionTracker(None, max_step_mm=50.0)
    assert [p.update(v) for v in (0.0, 100.0, 300.0, 5.0, 10.0)] == [0.0, 100.0, 300.0, 5.0, 10.0]
    assert p.resets == 1
    w = PositionTracker(1638.4, max_step_mm=50.0)  # 16-bit counter at 40 counts/mm
    vals = [w.update(v) for v in (1600.0, 1630.0, 10.0, 40.0)]  # a wrap, not a reset
    assert vals == pytest.approx([1600.0, 1630.0, 1648.4, 1678.4]) and w.resets == 0
    assert w.update(800.0) == pytest.approx(2438.4) and w.update(0.0) == 0.0 and w.resets == 1


def test_tare_from_last_samples_or_pending_until_next():
    t = ForceTare(samples=3, at_start=False)
    assert t.request() is False and t.pending  # nothing seen yet: the next 3 samples
    assert [t.observe(v) for v in (1.0, 2.0, 3.0)] == [False, False, True]
    assert t.value == 2.0 and t.used == 3
    for v in (10.0, 11.0, 12.0, 13.0):
        t.observe(v)
    assert t.request() is True and t.value == 12.0  # the last 3


def _can(can_id: int, data: bytes, t_ns: int) -> RawRecord:
    return RawRecord(RecordKind.CAN_FRAME, t_ns, t_ns, data, can_id, len(data))


def test_chain_calibration_counts_per_mm_direction_wrap_gain_and_replay_determinism():
    settings = can_settings("x", interface="virtual")
    cal = CalibrationSettings(tare_samples=4, counts_per_mm=40.0, direction=-1, force_gain=1.5)
    records = []
    for i in range(3000):  # 3000 samples at 1 kHz, bar at 1000 mm/s: 3000 mm, the counter wraps once
        t_us, t_ns = i * 1000, 10**9 + i * 1_000_000 + 300_000
        f = force_frame(2.0 if i < 100 else 7.0, t_us)
        records.append(_can(f.can_id, f.data, t_ns))
        e = encoder_frame(i * 1.0, t_us)
        records.append(_can(e.can_id, e.data, t_ns + 1000))

    def run() -> list:
        chain = SignalChain([settings], cal)  # the source is named "can"
        out = []
        for k, r in enumerate(records):
            if k == 4000:
                out.append(("tare", chain.tare()))
            res = chain.feed("can", r)
            assert not isinstance(res, Rejection)
            out.extend(res)
        return out

    first, second = run(), run()
    assert first == second  # same records, same tare point: the same samples, bit for bit
    force = [s.value for s in first if not isinstance(s, tuple) and s.signal is Signal.FORCE]
    pos = [s.value for s in first if not isinstance(s, tuple) and s.signal is Signal.POSITION]
    assert force[0] == 0.0 and force[150] == pytest.approx((7.0 - 2.0) * 1.5)  # tared at start, gain 1.5
    assert force[-1] == 0.0  # the tare on command at record 4000 (sample 2000) took the last 4 forces
    assert pos[2999] == pytest.approx(-2999.0) and np.all(np.diff(pos) < 0)  # unwrapped, direction -1
    tare = next(x[1] for x in first if isinstance(x, tuple))
    assert tare == {"can": {"status": "applied", "tare_n": 7.0, "samples": 4}}


def test_device_time_counter_wrap_is_unwrapped():
    """The can profile's uint32 microsecond clock wraps after 4294.967296 s; time goes on."""
    settings = can_settings("x", interface="virtual")
    chain = SignalChain([settings], CalibrationSettings(tare_at_start=False))
    start_us = 2**32 - 3000  # 3 ms before the wrap
    out = []
    for i in range(10):
        t_us = (start_us + i * 1000) & 0xFFFFFFFF
        f = force_frame(1.0, t_us)
        res = chain.feed("can", _can(f.can_id, f.data, 5 * 10**9 + i * 1_000_000 + 200_000))
        assert not isinstance(res, Rejection)
        out.extend(res)
    dev = [s.device_t_s for s in out]
    np.testing.assert_allclose(np.diff(dev), 0.001, atol=1e-9)  # no jump back at the wrap
    assert dev[-1] == pytest.approx((start_us + 9000) * 1e-6)
    assert chain.calibration()["sources"]["can"]["clocks"]["0x101"]["resets"] == 0
