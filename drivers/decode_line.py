"""Decoding of text lines (separator or regex protocols) into readings, with a reason for each reject."""

from __future__ import annotations

import math
import re

import numpy as np
from stemflex.config.sources import FieldSettings, SerialSourceSettings
from stemflex.drivers.reading import Reading, Readings, decode_each
from stemflex.drivers.record_batch import RecordBatch
from stemflex.drivers.records import RawRecord, RecordFlags, RecordKind, Rejection

# what a device prints as a number; Python's float() is laxer ("1_0", "infinity", " 1")
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_NOT_FINITE = re.compile(r"[+-]?(?:nan|inf|ovf)", re.IGNORECASE)  # Arduino prints nan, inf, ovf
_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")
# the flags as plain ints: a test on int(record.flags) costs no IntFlag object per record
_LINE_OVERLONG = int(RecordFlags.LINE_OVERLONG)
_LINE_PARTIAL = int(RecordFlags.LINE_PARTIAL)
_SERIAL_LINE = RecordKind.SERIAL_LINE


def parse_field(text: str, field: FieldSettings) -> float | Rejection:
    """One field's text -> value in the field's unit (scale, offset, unit factor, range check)."""
    text = text.strip()
    if not _NUMBER.fullmatch(text):
        if _NOT_FINITE.fullmatch(text):
            return Rejection("not_finite", text)
        return Rejection("number_format", text[:40])
    raw = float(text)
    value = (raw * field.scale + field.offset) * field.factor
    if not math.isfinite(value):
        return Rejection("not_finite", text[:40])
    if (field.min is not None and value < field.min) or (field.max is not None and value > field.max):
        return Rejection("out_of_range", f"{field.role} {value:g}")
    return value


class LineDecoder:
    """Decodes the lines of one serial source. Never raises on a record's content."""

    def __init__(self, settings: SerialSourceSettings) -> None:
        p = settings.protocol
        self._encoding = p.encoding
        self._separator = p.separator
        self._regex = re.compile(p.regex) if p.regex else None
        self._ncols = len(p.columns)
        self._skip = [re.compile(s) for s in p.skip]
        # (index or group name, role, settings)
        self._fields: list[tuple[int | str, str, FieldSettings]] = []
        for name, f in p.fields.items():
            if f.role == "ignore":
                continue
            key: int | str = p.columns.index(name) if self._separator is not None else name
            self._fields.append((key, f.role, f))

    def decode(self, record: RawRecord) -> Reading | Rejection:
        if record.kind != _SERIAL_LINE:
            return Rejection("wrong_kind", f"kind {int(record.kind)} at a serial decoder")
        flags = int(record.flags)
        if flags & _LINE_OVERLONG:
            return Rejection("overlong_line", f"{len(record.data)} bytes")
        if flags & _LINE_PARTIAL:
            return Rejection("partial_line", f"{len(record.data)} bytes")
        try:
            text = record.data.decode(self._encoding)
        except (UnicodeDecodeError, LookupError):
            return Rejection("encoding", record.data[:20].hex())
        if _CONTROL.search(text):
            return Rejection("encoding", "control character")
        text = text.strip()
        if not text:
            return Rejection("empty_line")
        for pattern in self._skip:
            if pattern.search(text):
                return Rejection("status_line", text[:60])
        if self._regex is not None:
            m = self._regex.fullmatch(text)
            if m is None:
                return Rejection("no_match", text[:60])
            parts: list[str] | None = None
            groups = m.groupdict()
        else:
            parts = text.split(self._separator)
            if len(parts) != self._ncols:
                return Rejection("field_count", f"{len(parts)} fields, expected {self._ncols}")
            groups = {}
        values: dict[str, float] = {}
        for key, role, f in self._fields:
            raw = parts[key] if parts is not None and isinstance(key, int) else groups.get(str(key))
            if raw is None:
                return Rejection("field_missing", str(key))
            v = parse_field(raw, f)
            if isinstance(v, Rejection):
                return v
            values[role] = v
        return Reading(values.get("force"), values.get("position"), values.get("device_time"))

    def decode_batch(self, batch: RecordBatch, rows: np.ndarray) -> Readings:
        """``decode`` of each of ``rows`` (text parsing goes one line at a time)."""
        return decode_each(self.decode, batch, rows)
