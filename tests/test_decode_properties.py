"""Property tests: arbitrary bytes and frames at every decoder never raise, and nothing that is not a
well-formed record becomes a sample."""

from __future__ import annotations

import math
import re

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from stemflex.config.sources import (
    CalibrationSettings,
    CanFrameSettings,
    CanSignalSettings,
    CanSourceSettings,
    FieldSettings,
    LineProtocolSettings,
    SerialSourceSettings,
    can_settings,
    socem_settings,
)
from stemflex.drivers.chain import SignalChain
from stemflex.drivers.decode_can import CanDecoder
from stemflex.drivers.decode_line import LineDecoder
from stemflex.drivers.line_framer import LineFramer
from stemflex.drivers.reading import Reading
from stemflex.drivers.records import CanFlags, RawRecord, RecordFlags, RecordKind, Rejection

SOCEM = socem_settings("/dev/null")
CAN = can_settings("unused")
STRICT_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")

line_bytes = st.one_of(
    st.binary(max_size=80),
    # near-misses of the real format: numbers, separators, junk characters
    st.lists(st.sampled_from(["1", "2.5", "-0.3", "|", "nan", "inf", "e", " ", "x", "\x00", "\xff", "1e400"]),
             max_size=8).map(lambda parts: "".join(parts).encode("latin-1")),
)
flags = st.sampled_from([RecordFlags.NONE, RecordFlags.LINE_PARTIAL, RecordFlags.LINE_OVERLONG])


def _line(data: bytes, f: RecordFlags = RecordFlags.NONE) -> RawRecord:
    return RawRecord(RecordKind.SERIAL_LINE, 1, 2, data, flags=f)


@settings(max_examples=400, deadline=None)
@given(line_bytes, flags)
def test_line_decoder_never_raises_and_only_accepts_well_formed_lines(data: bytes, f: RecordFlags):
    out = LineDecoder(SOCEM).decode(_line(data, f))
    if isinstance(out, Rejection):
        assert out.reason and isinstance(out.detail, str)
        return
    # accepted: an independent check that it really is `<in>|<N>|<ms>` with values in range
    assert isinstance(out, Reading) and f == RecordFlags.NONE
    parts = data.decode("ascii").strip().split("|")
    assert len(parts) == 3 and all(STRICT_NUMBER.fullmatch(p.strip()) for p in parts)
    assert out.position == float(parts[0]) * 25.4 and out.force == float(parts[1])
    assert math.isfinite(out.force) and -500 <= out.force <= 500 and out.device_time_s >= 0


@settings(max_examples=300, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(-390, 39000), st.integers(-10, 10**9))
def test_socem_lines_as_printed_decode_to_the_printed_values(force: float, inches: float, ms: int):
    line = f"{inches:.2f}|{force:.3f}|{ms}".encode()
    out = LineDecoder(SOCEM).decode(_line(line))
    printed = float(f"{force:.3f}")
    if not math.isfinite(printed) or abs(printed) > 500 or ms < 0:
        assert isinstance(out, Rejection) and out.reason in {"not_finite", "out_of_range"}
    else:
        assert out == Reading(printed, float(f"{inches:.2f}") * 25.4, ms * 0.001)


def _frame(can_id: int, data: bytes, f: CanFlags = CanFlags.NONE) -> RawRecord:
    return RawRecord(RecordKind.CAN_FRAME, 1, 2, data, can_id, len(data), f)


can_flags = st.sampled_from([CanFlags.NONE, CanFlags.EXTENDED_ID, CanFlags.REMOTE, CanFlags.ERROR_FRAME,
                             CanFlags.FD])


@settings(max_examples=400, deadline=None)
@given(st.one_of(st.integers(0, 0x1FFFFFFF), st.sampled_from([0x101, 0x102])), st.binary(max_size=64),
       can_flags)
def test_can_decoder_never_raises_and_checks_id_dlc_and_range(can_id: int, data: bytes, f: CanFlags):
    out = CanDecoder(CAN).decode(_frame(can_id, data, f))
    if isinstance(out, Rejection):
        return
    assert can_id in (0x101, 0x102) and len(data) == 8 and f in (CanFlags.NONE, CanFlags.FD)
    if can_id == 0x101:
        assert out.force == int.from_bytes(data[:4], "little", signed=True) * 0.001
        assert abs(out.force) <= 500
    else:
        assert out.position == int.from_bytes(data[:2], "little")
    assert out.device_time_s == int.from_bytes(data[4:8], "little") * 1e-6


FLOAT_BE = CanSourceSettings(
    name="f", interface="virtual", channel="x",
    frames=[CanFrameSettings(arbitration_id=0x18FF0001, extended_id=True, signals={
        "force": CanSignalSettings(role="force", unit="kN", start_byte=0, length=4, type="float",
                                   byte_order="big", min=-2.0, max=2.0),
        "pos": CanSignalSettings(role="position", unit="mm", start_byte=4, length=2, signed=True,
                                 byte_order="big", scale=0.1),
    })],
)


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=0, max_size=10), st.booleans())
def test_float_big_endian_layout_rejects_nan_and_short_frames(data: bytes, ext: bool):
    import struct

    f = CanFlags.EXTENDED_ID if ext else CanFlags.NONE
    out = CanDecoder(FLOAT_BE).decode(_frame(0x18FF0001, data, f))
    if isinstance(out, Rejection):
        return
    assert ext and len(data) >= 6
    (kn,) = struct.unpack(">f", data[:4])
    assert math.isfinite(kn) and abs(kn) <= 2.0 and out.force == kn * 1000.0
    assert out.position == int.from_bytes(data[4:6], "big", signed=True) * 0.1


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(max_size=40), max_size=20), st.integers(8, 32))
def test_framer_loses_no_byte(chunks: list[bytes], limit: int):
    """Every byte received but the terminators is in exactly one record, in order."""
    fr = LineFramer("\n", limit)
    records = [r for c in chunks for r in fr.feed(c, 0, 0)]
    tail = fr.cut(0, 0)
    if tail is not None:
        records.append(tail)
    assert b"".join(r.data for r in records) == b"".join(chunks).replace(b"\n", b"")
    assert all(len(r.data) <= limit for r in records)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["socem", "can", "nope"]), st.binary(max_size=12),
                          st.integers(0, 0x7FF)), max_size=30))
def test_chain_with_garbage_never_raises_and_emits_only_finite_samples(items):
    chain = SignalChain([SOCEM, CAN], CalibrationSettings(tare_samples=2))
    t = 0
    for name, data, can_id in items:
        t += 1_000_000
        rec = _frame(can_id, data) if name == "can" else RawRecord(RecordKind.SERIAL_LINE, t, t, data)
        out = chain.feed(name, rec)
        if not isinstance(out, Rejection):
            assert all(math.isfinite(s.value) and math.isfinite(s.t_s) for s in out)
    assert sum(chain.counters().values()) <= len(items)


def test_regex_protocol_with_named_groups():
    settings_ = SerialSourceSettings(
        name="rx", port="/dev/null", terminator="\n",
        protocol=LineProtocolSettings(
            separator=None, regex=r"F=(?P<f>\S+) X=(?P<x>\S+)",
            fields={
                "f": FieldSettings(role="force", unit="lbf"),
                "x": FieldSettings(role="position", unit="cm"),
            },
        ),
    )
    dec = LineDecoder(settings_)
    assert dec.decode(_line(b"F=2 X=1.5")) == Reading(2 * 4.4482216152605, 15.0, None)
    assert dec.decode(_line(b"F=2 Y=1.5")).reason == "no_match"
    assert dec.decode(_line(b"F=two X=1.5")).reason == "number_format"


number_text = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(-1e7, 1e7).map(lambda v: f"{v:.3f}"),
    st.integers(-(10**12), 10**12).map(str),
    st.sampled_from(["1e999", "-1e-400", "-0", "+.5", "5.", "00012", "1_0", "0x10", "1 ", "١"]),
)
plain_or_not = st.one_of(
    st.lists(number_text, min_size=3, max_size=3).map(lambda p: "|".join(p).encode()),
    st.lists(number_text, min_size=1, max_size=5).map(lambda p: "|".join(p).encode()),
    line_bytes,
)


@settings(max_examples=200, deadline=None)
@given(lines=st.lists(st.tuples(plain_or_not, flags), min_size=1, max_size=40))
def test_line_batches_decode_as_each_line_alone(lines: list[tuple[bytes, RecordFlags]]):
    """The numpy parse of plain-number lines gives the values (sign of zero included) and the
    rejections of decode(), line for line, mixed with lines it leaves to decode()."""
    from stemflex.drivers.record_batch import RecordBatch

    dec = LineDecoder(SOCEM)
    records = [RawRecord(RecordKind.SERIAL_LINE, i, i, data, flags=f) for i, (data, f) in enumerate(lines)]
    got = dec.decode_batch(RecordBatch.from_records([("socem", r) for r in records]), np.arange(len(records)))
    for k, record in enumerate(records):
        want, have = dec.decode(record), got.item(k)
        assert have == want
        if isinstance(want, Reading):
            assert [None if v is None else math.copysign(1.0, v) for v in have] == [
                None if v is None else math.copysign(1.0, v) for v in want
            ]


def test_a_long_batch_with_one_bad_line_at_the_end_decodes_line_by_line():
    """The whole-batch check of plain lines fails on the last line: every line still decodes as
    alone (and the check takes linear time: no backtracking through the lines before)."""
    from stemflex.drivers.record_batch import RecordBatch

    dec = LineDecoder(SOCEM)
    lines = [f"{k / 100:.2f}|{k % 7 * 1.25:.3f}|{k * 2}".encode() for k in range(3000)] + [b"12|34|5x"]
    records = [RawRecord(RecordKind.SERIAL_LINE, i, i, line) for i, line in enumerate(lines)]
    got = dec.decode_batch(RecordBatch.from_records([("socem", r) for r in records]), np.arange(len(records)))
    assert [got.item(k) for k in range(len(records))] == [dec.decode(r) for r in records]
    assert got.item(len(records) - 1) == Rejection("number_format", "5x")
