"""The "can" profile end to end: SLCAN emulator on a pty through python-can's real slcan interface,
and the virtual-bus emulator through python-can's virtual interface."""

from __future__ import annotations

import time

import numpy as np
import pytest
from source_records import take
from stemflex.config.sources import CAN_ENCODER_COUNTS_PER_MM, can_settings, profile_calibration
from stemflex.drivers.chain import SignalChain
from stemflex.drivers.emulators import PlayerConfig, PlotRun, Trace
from stemflex.drivers.emulators.can_frames import CAN_GARBAGE, VIRTUAL_GARBAGE
from stemflex.drivers.emulators.slcan import SlcanEmulator
from stemflex.drivers.emulators.virtual import VirtualCanEmulator
from stemflex.drivers.records import Rejection, Signal
from stemflex.drivers.source import SourceLost, make_source

COUNT_MM = 1.0 / CAN_ENCODER_COUNTS_PER_MM


def _drain(src, seconds: float, until_quiet: bool = False) -> list:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        r = src.recv(0.05)
        if r is not None:
            out.append(r)
        elif until_quiet:
            break
    return out


def _check_values(chain: SignalChain, name: str, records, log: dict, reasons: dict, injected) -> None:
    samples = []
    for r in records:
        o = chain.feed(name, r)
        if not isinstance(o, Rejection):
            samples.extend(o)
    force = [s for s in samples if s.signal is Signal.FORCE]
    pos = [s for s in samples if s.signal is Signal.POSITION]
    n = log["force_n"].size
    assert n > 200 and len(force) == len(pos) == n  # frames received = frames sent
    # force: int32 mN, so within 0.5 mN (+ float rounding) of the value sent; tare at start is the
    # mean of the first 50 (bar standing still, force 0 + noise 0)
    np.testing.assert_allclose([s.value for s in force], log["force_n"], rtol=0, atol=0.0005 + 1e-9)
    # position: floor to a count of 1/40 mm, unwrapped across the 16-bit counter's wraps
    got = np.array([s.value for s in pos])
    assert np.all(got <= log["position_mm"] + 1e-9) and np.all(got > log["position_mm"] - COUNT_MM)
    np.testing.assert_allclose([s.device_t_s for s in force], log["device_s"], rtol=0, atol=1e-12)
    expected: dict[str, int] = {}
    for kind, k in injected.items():
        expected[reasons[kind]] = expected.get(reasons[kind], 0) + k
    assert sum(injected.values()) >= 4
    assert chain.counters() == expected


def test_slcan_adapter_through_python_can_slcan():
    # 2100 mm at 2000 mm/s: the 16-bit encoder counter (1638.4 mm) wraps once
    trace = Trace(np.array([0.0, 700.0, 1400.0, 2100.0]), np.array([0.0, 30.0, 5.0, 12.0]))
    cfg = PlayerConfig(rate_hz=500, speed_mm_s=2000.0, pause_s=0.2, garbage_rate=0.02, seed=3)
    emu = SlcanEmulator([PlotRun(trace, 0.2)], cfg)
    path = emu.start()
    settings = can_settings(path)
    try:
        with make_source(settings) as src:
            records = _drain(src, 1.6)
            emu.muted = True
            records += _drain(src, 0.5, until_quiet=True)
            emu.unplug()  # pulled out while open: python-can's slcan fails, the source says lost
            with pytest.raises(SourceLost):
                for _ in range(40):
                    assert src.recv(0.05) is None
    finally:
        emu.stop()
    assert emu.commands[:3] == ["C", "S6", "O"]  # python-can: close, 500 kbit/s, open
    assert emu.bitrate_code == "6"
    chain = SignalChain([settings], profile_calibration("can"))
    _check_values(chain, "can", records, emu.log.arrays(), CAN_GARBAGE, emu.injected)
    assert emu.log.arrays()["position_mm"][-1] == pytest.approx(2100.0)


def test_slcan_answers_version_and_transmit_like_an_adapter():
    emu = SlcanEmulator([Trace.ramp()], PlayerConfig(rate_hz=50))
    path = emu.start()
    try:
        import can

        bus = can.Bus(interface="slcan", channel=path, bitrate=250000, sleep_after_open=0)
        try:
            assert bus.get_version(1.0) == (10, 13)  # "V1013": hardware 10, software 13
            assert bus.get_serial_number(1.0) == "EMU1"
            bus.send(can.Message(arbitration_id=0x7E0, data=b"\x01\x02", is_extended_id=False))
            time.sleep(0.1)
        finally:
            bus.shutdown()
    finally:
        emu.stop()
    assert emu.bitrate_code == "5"
    assert emu.transmitted == [b"t7E020102"]
    assert emu.commands[-1] == "C"


def test_virtual_bus_emulator_with_error_frames():
    trace = Trace.ramp(length_mm=400.0, peak_n=40.0, stems=4)
    cfg = PlayerConfig(rate_hz=500, speed_mm_s=500.0, pause_s=0.2, garbage_rate=0.03, seed=11)
    settings = can_settings("stemflex-test-virtual", interface="virtual")
    with make_source(settings) as src:  # the receiver first: a virtual bus keeps no history
        emu = VirtualCanEmulator([PlotRun(trace, 0.2)], cfg, channel="stemflex-test-virtual")
        emu.start()
        try:
            records = _drain(src, 1.0)
        finally:
            emu.stop()
        records += _drain(src, 0.5, until_quiet=True)
    _check_values(SignalChain([settings], profile_calibration("can")), "can", records, emu.log.arrays(),
                  VIRTUAL_GARBAGE, emu.injected)


def test_buffered_port_serves_bytes_in_order_and_times_out():
    import os
    import tty

    import serial
    from stemflex.drivers import protocol_buffered

    protocol_buffered.register()
    master, slave = os.openpty()
    tty.setraw(slave)
    port = serial.serial_for_url("buffered://" + os.ttyname(slave), timeout=2.0)
    try:
        assert isinstance(port, protocol_buffered.BufferedSerial)
        frame = b"t1018" + b"00" * 8 + b"\r"
        os.write(master, frame)
        first = port.read(1)
        assert len(port._rbuf) > 1  # one system call took more than the byte asked for
        assert first + b"".join(port.read(1) for _ in range(len(frame) - 1)) == frame
        port.timeout = 0.1
        t0 = time.monotonic()
        # nothing: the port's timeout (a lower bound: a busy machine only makes it later)
        assert port.read(1) == b"" and time.monotonic() - t0 >= 0.09
    finally:
        port.close()
        os.close(master)
        os.close(slave)


def test_receive_filters_reach_python_can():
    from stemflex.config.sources import CanFilterSettings

    settings = can_settings("filter-test", interface="virtual").model_copy(
        update={"filters": [CanFilterSettings(can_id=0x101, can_mask=0x7FF)]}
    )
    with make_source(settings) as src:
        emu = VirtualCanEmulator([Trace.ramp()], PlayerConfig(rate_hz=200), channel="filter-test")
        emu.start()
        try:
            records = take(src, 41)
        finally:
            emu.stop()
    assert {r.can_id for r in records} == {0x101}  # encoder frames filtered out


def test_garbage_text_from_an_slcan_adapter_is_counted_not_fatal():
    emu = SlcanEmulator([Trace.ramp()], PlayerConfig(rate_hz=100))
    path = emu.start()
    settings = can_settings(path)
    try:
        with make_source(settings) as src:
            take(src, 11)
            emu.write(b"tZZZ8\r" + b"t1018XYZ\r" + b"t1\r")  # lines python-can's slcan cannot parse
            records = take(src, 21)  # the frames after those lines
            assert src.bus_errors == 3
            # (non-UTF-8 bytes make python-can report a read error: the source is then lost and reopened)
    finally:
        emu.stop()
    assert {r.can_id for r in records} == {0x101, 0x102}  # and it goes on
