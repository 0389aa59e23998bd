"""The socem profile end to end: SocemEmulator on a real pty -> SerialSource (pyserial) -> SignalChain."""

from __future__ import annotations

import time

import numpy as np
import pytest
from source_records import take
from stemflex.config.sources import CalibrationSettings, socem_settings
from stemflex.drivers.chain import SignalChain
from stemflex.drivers.emulators import PlayerConfig, PlotRun, Trace
from stemflex.drivers.emulators.socem import SOCEM_GARBAGE, SocemEmulator
from stemflex.drivers.records import Rejection, Sample, Signal
from stemflex.drivers.source import SourceLost, make_source

IN = 25.4


def _collect(src, seconds: float) -> list:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        r = src.recv(0.05)
        if r is not None:
            out.append(r)
    return out


def _feed(chain: SignalChain, name: str, records) -> tuple[list[Sample], list[Rejection]]:
    samples, rejections = [], []
    for r in records:
        o = chain.feed(name, r)
        (rejections.append(o) if isinstance(o, Rejection) else samples.extend(o))
    return samples, rejections


def test_socem_values_tare_and_garbage_through_a_pty():
    trace = Trace.ramp(length_mm=300.0, peak_n=25.0, stems=3)
    cfg = PlayerConfig(rate_hz=400, speed_mm_s=500.0, pause_s=0.15, noise_n=0.05, force_zero_n=2.5,
                       garbage_rate=0.03, seed=7)
    emu = SocemEmulator([PlotRun(trace, 0.15)], cfg)
    path = emu.start()
    try:
        settings = socem_settings(path)
        with make_source(settings) as src:
            records = _collect(src, 1.2)
            emu.muted = True  # the device stops printing; take what is in flight before closing
            records += _collect(src, 0.1)
    finally:
        emu.stop()
    assert emu.commands[:2] == ["s", "x"]  # the source started and stopped the device
    chain = SignalChain([settings], CalibrationSettings(tare_samples=20))
    samples, rejections = _feed(chain, "socem", records)
    log = emu.log.arrays()
    n = log["force_n"].size
    assert n > 300
    force = [s for s in samples if s.signal is Signal.FORCE]
    pos = [s for s in samples if s.signal is Signal.POSITION]
    assert len(force) == len(pos) == n  # every data line sent became one force and one position sample
    # positions: exactly the printed inches in mm, and within the printed 0.005 in of the true travel
    got_pos = np.array([s.value for s in pos])
    np.testing.assert_array_equal(got_pos, log["position_mm"])
    # forces: printed value minus the tare, the mean of the first 20 printed forces (bar standing still)
    tare = np.mean(log["force_n"][:20])
    assert tare == pytest.approx(2.5, abs=0.05)
    np.testing.assert_allclose([s.value for s in force], log["force_n"] - tare, rtol=0, atol=1e-12)
    np.testing.assert_allclose([s.device_t_s for s in force], log["device_s"], rtol=0, atol=1e-12)
    # every injected garbage line is counted under its reason; "Started!" is the first line after open
    counts = chain.counters()
    expected: dict[str, int] = {"partial_line": 1}
    for kind, k in emu.injected.items():
        reason = SOCEM_GARBAGE[kind]
        expected[reason] = expected.get(reason, 0) + k * (2 if kind == "overlong" else 1)
    assert sum(emu.injected.values()) >= 5
    assert counts == expected
    assert len(rejections) == sum(expected.values())
    # the aligned timeline: monotonic, never after the arrival of the record
    t = np.array([s.t_s for s in force])
    assert np.all(np.diff(t) >= 0)
    arrival = np.array([r.host_mono_ns / 1e9 for r in records if chain_ok(settings, r)])
    assert np.all(t <= arrival + 1e-9)
    # device clock vs host: aligned times track arrival (a few ms of pty latency; a loaded machine
    # may delay a few records much longer, which is what alignment removes)
    assert np.median(arrival - t) < 0.01 and np.max(arrival - t) < 0.5


def chain_ok(settings, record) -> bool:
    """Whether a fresh decoder accepts the record (to pair data lines with their arrival times)."""
    from stemflex.drivers.decode_line import LineDecoder

    return not isinstance(LineDecoder(settings).decode(record), Rejection)


def test_device_commands_calibration_and_host_tare():
    """``<n>c`` rescales the device's forces; ``t`` zeroes them on the device; host tare() on command."""
    flat = Trace(np.array([0.0, 1e6]), np.array([10.0, 10.0]))  # 10 N all along
    emu = SocemEmulator([PlotRun(flat, 0.0)], PlayerConfig(rate_hz=200, speed_mm_s=1.0, pause_s=0.0))
    path = emu.start()
    settings = socem_settings(path)
    chain = SignalChain([settings], CalibrationSettings(tare_at_start=False, force_gain=1.0))
    try:
        with make_source(settings) as src:
            before = _collect(src, 0.3)
            src.send(b"-14100c")  # factor -7050 -> -14100: the device prints half the force
            time.sleep(0.05)
            after_cal = _collect(src, 0.3)
            s1, _ = _feed(chain, "socem", before + after_cal)
            result = chain.tare()
            after_tare = _collect(src, 0.2)
    finally:
        emu.stop()
    f1 = [s.value for s in s1 if s.signal is Signal.FORCE]
    assert f1[0] == 10.0 and f1[-1] == 5.0
    assert chain.counters()["status_line"] == 1  # "Calibration factor: -14100" skipped, not data
    assert result["socem"] == {"status": "applied", "tare_n": 5.0, "samples": 50}
    s2, _ = _feed(chain, "socem", after_tare)
    assert [s.value for s in s2 if s.signal is Signal.FORCE] == [0.0] * (len(s2) // 2)
    assert chain.calibration()["sources"]["socem"]["tare_n"] == 5.0


def test_sequence_of_plots_with_pauses_and_host_calibration():
    """Two plots, the bar standing still between them; direction -1 and a force gain applied."""
    a = Trace(np.array([0.0, 100.0]), np.array([4.0, 4.0]))
    b = Trace(np.array([0.0, 50.0]), np.array([8.0, 8.0]))
    cfg = PlayerConfig(rate_hz=500, speed_mm_s=400.0)
    emu = SocemEmulator([PlotRun(a, 0.1), PlotRun(b, 0.3)], cfg)
    path = emu.start()
    settings = socem_settings(path)
    try:
        with make_source(settings) as src:
            records = _collect(src, 1.0)
            emu.muted = True
            records += _collect(src, 0.1)
    finally:
        emu.stop()
    chain = SignalChain([settings], CalibrationSettings(tare_samples=10, direction=-1, force_gain=2.0))
    samples, _ = _feed(chain, "socem", records)
    force = np.array([s.value for s in samples if s.signal is Signal.FORCE])
    pos = np.array([s.value for s in samples if s.signal is Signal.POSITION])
    assert pos[-1] == pytest.approx(-150.0, abs=0.127)  # both plots travelled, sign flipped
    assert pos.min() >= -150.0 - 0.127 and pos.max() <= 0.0
    standing = pos == -round(100.0 / IN, 2) * IN  # between the plots: the bar stands still, no force
    assert standing.sum() >= 0.25 * 500
    # (the first and last of them may be the plots' ends, which print the same 0.01 in)
    assert np.all(force[standing][1:-1] == 0.0)
    assert set(np.round(force[(pos < -1) & (pos > -99)], 6)) == {8.0}
    assert set(np.round(force[(pos < -101) & (pos > -149)], 6)) == {16.0}


def test_unplug_raises_source_lost_and_the_same_path_comes_back():
    emu = SocemEmulator([Trace.ramp()], PlayerConfig(rate_hz=200))
    path = emu.start()
    settings = socem_settings(path)
    src = make_source(settings)
    try:
        src.open()
        assert take(src, 1)
        emu.unplug()
        with pytest.raises(SourceLost):
            for _ in range(100):
                src.recv(0.05)
        src.close()
        with pytest.raises(SourceLost):
            src.open()  # the port is gone
        emu.replug()
        src.open()
        records = take(src, 21)  # the replugged device streams again (a hung one fails the take)
        assert all(r.data == b"Started!" or r.data.count(b"|") == 2 for r in records)
        src.close()
    finally:
        emu.stop()


def test_serial_source_cuts_partial_and_overlong_lines_on_a_pty():
    import os
    import tty

    from stemflex.drivers.records import RecordFlags

    master, slave = os.openpty()
    tty.setraw(slave)
    settings = socem_settings(os.ttyname(slave)).model_copy(update={"line_timeout_s": 0.2})
    src = make_source(settings)
    try:
        src.open()
        assert os.read(master, 10) == b"s"  # the start command
        os.write(master, b"0.00|0.000|0\r\n")  # first line after open: its start may have been missed
        first = src.recv(1.0)
        assert first.flags == RecordFlags.LINE_PARTIAL and first.data == b"0.00|0.000|0"
        os.write(master, b"12.3")
        t0 = time.monotonic()
        cut = src.recv(60.0)  # 60 s: a bound for a hung test
        assert cut.flags == RecordFlags.LINE_PARTIAL and cut.data == b"12.3"
        # not before the line timeout (a lower bound: a busy machine only makes it later)
        assert time.monotonic() - t0 >= 0.18
        os.write(master, b"4|1.000|5\r\n1.00|2.000|3\r\n" + b"9" * 300 + b"\r\n")
        rest, good, long1, long2 = (src.recv(1.0) for _ in range(4))
        assert rest.flags == RecordFlags.LINE_PARTIAL and rest.data == b"4|1.000|5"  # the cut line's end
        assert good.flags == RecordFlags.NONE and good.data == b"1.00|2.000|3"
        assert long1.flags == long2.flags == RecordFlags.LINE_OVERLONG
        assert (len(long1.data), len(long2.data)) == (256, 44)
        chain = SignalChain([settings], CalibrationSettings(tare_at_start=False))
        out = [chain.feed("socem", r) for r in (first, cut, rest, good, long1, long2)]
        assert [o.reason if isinstance(o, Rejection) else "ok" for o in out] == [
            "partial_line", "partial_line", "partial_line", "ok", "overlong_line", "overlong_line"]
        os.close(master)  # the device goes away
        master = -1
        with pytest.raises(SourceLost):
            src.recv(1.0)
    finally:
        src.close()
        for fd in (master, slave):
            if fd >= 0:
                os.close(fd)
