"""Decoding of text lines (separator or regex protocols) into readings, with a reason for each reject."""

from __future__ import annotations

import math
import re

import numpy as np
from stemflex.config.sources import FieldSettings, SerialSourceSettings
from stemflex.drivers.reading import SLOTS, Reading, Readings, decode_each
from stemflex.drivers.record_batch import RecordBatch
from stemflex.drivers.records import RawRecord, RecordFlags, RecordKind, Rejection

# what a device prints as a number; Python's float() is laxer ("1_0", "infinity", " 1")
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
# the same strings as _NUMBER, written without two ways to split a run of digits (so that a joined
# batch of lines cannot make the regex engine backtrack exponentially)
_PLAIN_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
_NOT_FINITE = re.compile(r"[+-]?(?:nan|inf|ovf)", re.IGNORECASE)  # Arduino prints nan, inf, ovf
_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")
# the flags as plain ints: a test on int(record.flags) costs no IntFlag object per record
_LINE_OVERLONG = int(RecordFlags.LINE_OVERLONG)
_LINE_PARTIAL = int(RecordFlags.LINE_PARTIAL)
_SERIAL_LINE = RecordKind.SERIAL_LINE


def _ascii_compatible(encoding: str) -> bool:
    """Whether plain ASCII digits and separators are the same bytes in ``encoding``."""
    try:
        return "0123456789+-.eE|,;: \t".encode(encoding) == b"0123456789+-.eE|,;: \t"
    except (LookupError, UnicodeEncodeError):
        return False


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
        # batches: lines of plain numbers are parsed all at once (numpy), anything else one by one
        self._plain: re.Pattern[str] | None = None
        self._plain_lines_re: re.Pattern[str] | None = None
        self._skip_joined: list[re.Pattern[str]] | None = None
        if self._separator and self._regex is None and _ascii_compatible(self._encoding):
            sep, number = re.escape(self._separator), _PLAIN_NUMBER.pattern
            self._plain = re.compile(f"{number}(?:{sep}{number}){{{self._ncols - 1}}}")
            # a whole batch at once: its lines joined by newlines (atomic: linear time even when a
            # line near the end fails), the skip patterns searched line by line (MULTILINE); not for
            # patterns that mean something else once lines are joined
            line = f"(?>{self._plain.pattern})"
            self._plain_lines_re = re.compile(f"(?:{line}\n)*+{line}")
            if all(not any(t in pat for t in ("\\A", "\\Z", "(?<")) for pat in p.skip):
                self._skip_joined = [re.compile(pat, re.MULTILINE) for pat in p.skip]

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
        """``decode`` of each of ``rows``. Complete lines of plain numbers (no spaces, no other text,
        the common case) are parsed together with numpy; every other line, and every line whose
        values fail a check, goes through ``decode`` (same values, same rejections)."""
        if self._plain is None or rows.size == 0:
            return decode_each(self.decode, batch, rows)
        joined = self._all_plain(batch, rows)
        if joined is not None:  # the usual batch: every line plain, checked in a few C calls
            plain, texts, other = list(range(rows.size)), [joined], list[int]()
        else:
            plain, texts, other = self._plain_lines(batch, rows)
        out = Readings(rows.size)
        if other:
            out.put(other, decode_each(self.decode, batch, rows[other]))
        if not plain:
            return out
        sep = self._separator
        assert sep is not None  # set with the plain pattern
        numbers = np.fromstring(sep.join(texts), sep=sep)
        if numbers.size != len(plain) * self._ncols:  # cannot happen for lines the pattern took
            out.put(plain, decode_each(self.decode, batch, rows[plain]))
            return out
        table = numbers.reshape(len(plain), self._ncols)
        idx = np.asarray(plain)
        ok = np.ones(idx.size, bool)
        for key, role, f in self._fields:
            value = (table[:, int(key)] * f.scale + f.offset) * f.factor
            bad = ~np.isfinite(value)
            if f.min is not None:
                bad |= value < f.min
            if f.max is not None:
                bad |= value > f.max
            ok &= ~bad
            slot = SLOTS[role]
            out.values[idx, slot] = value
            out.present[idx, slot] = True
        failed = np.flatnonzero(~ok)
        if failed.size:  # a value out of range or not finite: that line's own rejection text
            out.present[idx[failed]] = False
            for k in failed.tolist():
                out.set(int(idx[k]), self.decode(batch.record(int(rows[idx[k]]))))
        return out

    def _all_plain(self, batch: RecordBatch, rows: np.ndarray) -> str | None:
        """The lines of ``rows`` joined by the separator if every one is a complete plain-number
        line that no skip pattern matches, else None."""
        if self._skip_joined is None:
            return None
        if np.any(batch.kind[rows] != _SERIAL_LINE) or np.any(batch.flags[rows] != 0):
            return None
        lengths = batch.data_length[rows] + 1  # each line and a newline
        ends = np.cumsum(lengths)
        index = np.arange(int(ends[-1])) + np.repeat(batch.data_start[rows] - (ends - lengths), lengths)
        raw = np.frombuffer(batch.buffer, np.uint8)
        if raw.size == 0:  # empty lines only
            return None
        joined = raw[np.minimum(index, raw.size - 1)]
        joined[ends - 1] = 10
        try:
            text = joined[:-1].tobytes().decode("ascii")
        except UnicodeDecodeError:
            return None
        if self._plain_lines_re.fullmatch(text) is None or any(p.search(text) for p in self._skip_joined):  # type: ignore[union-attr]
            return None
        return text.replace("\n", self._separator)

    def _plain_lines(self, batch: RecordBatch, rows: np.ndarray) -> tuple[list[int], list[str], list[int]]:
        """(positions in rows of complete plain-number lines, their texts, positions of the others)."""
        plain, texts, other = [], [], []
        fullmatch, skips = self._plain.fullmatch, self._skip  # type: ignore[union-attr]
        buf = batch.buffer
        clean = (batch.kind[rows] == _SERIAL_LINE) & (batch.flags[rows] == 0)
        starts, ends = batch.data_start[rows].tolist(), (batch.data_start + batch.data_length)[rows].tolist()
        for k, (a, b, good) in enumerate(zip(starts, ends, clean.tolist(), strict=True)):
            if good:
                try:
                    text = bytes(buf[a:b]).decode("ascii")
                except UnicodeDecodeError:
                    text = ""
                if text and fullmatch(text) and not any(p.search(text) for p in skips):
                    plain.append(k)
                    texts.append(text)
                    continue
            other.append(k)
        return plain, texts, other
