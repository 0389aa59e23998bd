"""Decoding of CAN frames into readings, by a configured layout or a DBC file (cantools).

``decode`` takes one record; ``decode_batch`` the rows of a RecordBatch at once (numpy over the
frames of each configured id), with the same values and the same rejections, record for record.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
from stemflex.config.sources import CanSignalSettings, CanSourceSettings, FieldSettings
from stemflex.drivers.reading import SLOTS, Reading, Readings, decode_each
from stemflex.drivers.record_batch import RecordBatch
from stemflex.drivers.records import CanFlags, RawRecord, RecordKind, Rejection


@dataclass(frozen=True, slots=True)
class _Signal:
    role: str
    slot: int  # SLOTS[role]
    start: int
    end: int
    fmt: struct.Struct | None  # floats and ints of 1, 2, 4 or 8 bytes; 3-byte ints use int.from_bytes
    dtype: np.dtype | None  # the numpy form of fmt (batch decoding)
    byteorder: str
    signed: bool
    field: FieldSettings
    # the field's numbers, read once (settings are frozen): value = (raw * scale + offset) * factor
    scale: float
    offset: float
    factor: float
    low: float  # field.min, -inf without one
    high: float  # field.max, +inf without one


_INT_CODES = {1: "b", 2: "h", 4: "i", 8: "q"}  # struct's signed ints by byte count (upper case: unsigned)


def _compile(sig: CanSignalSettings) -> _Signal:
    order = "<" if sig.byte_order == "little" else ">"
    fmt = None
    if sig.type == "float":
        fmt = struct.Struct(order + ("f" if sig.length == 4 else "d"))
    elif sig.length in _INT_CODES:
        code = _INT_CODES[sig.length]
        fmt = struct.Struct(order + (code if sig.signed else code.upper()))
    end = sig.start_byte + sig.length
    low = -math.inf if sig.min is None else sig.min
    high = math.inf if sig.max is None else sig.max
    dtype = None
    if fmt is not None:
        kind = "f" if sig.type == "float" else ("i" if sig.signed else "u")
        dtype = np.dtype(f"{order}{kind}{sig.length}")
    return _Signal(
        sig.role, SLOTS[sig.role], sig.start_byte, end, fmt, dtype, sig.byte_order, sig.signed, sig,
        sig.scale, sig.offset, sig.factor, low, high,
    )  # fmt: skip


def _check(value: float, f: FieldSettings) -> float | Rejection:
    if not math.isfinite(value):
        return Rejection("not_finite", f.role)
    if (f.min is not None and value < f.min) or (f.max is not None and value > f.max):
        return Rejection("out_of_range", f"{f.role} {value:g}")
    return value


# the flags as plain ints: a test on int(record.flags) costs no IntFlag object per record
_ERROR_FRAME = int(CanFlags.ERROR_FRAME)
_REMOTE = int(CanFlags.REMOTE)
_EXTENDED_ID = int(CanFlags.EXTENDED_ID)
_CAN_FRAME = RecordKind.CAN_FRAME


def _common(record: RawRecord) -> Rejection | None:
    if record.kind != _CAN_FRAME:
        return Rejection("wrong_kind", f"kind {int(record.kind)} at a CAN decoder")
    flags = int(record.flags)
    if flags & _ERROR_FRAME:
        return Rejection("error_frame", f"id {record.can_id:#x} data {record.data.hex()}")
    if flags & _REMOTE:
        return Rejection("remote_frame", f"id {record.can_id:#x}")
    return None


class CanDecoder:
    """Decodes the frames of one CAN source by its configured frame layout. Never raises."""

    def __init__(self, settings: CanSourceSettings) -> None:
        self._frames: dict[tuple[int, bool], tuple[int | None, int, list[_Signal]]] = {}
        for fr in settings.frames:
            sigs = [_compile(s) for s in fr.signals.values() if s.role != "ignore"]
            need = max((s.end for s in sigs), default=0)
            self._frames[(fr.arbitration_id, fr.extended_id)] = (fr.dlc, need, sigs)
        self._dbc = DbcDecoder(settings) if settings.dbc is not None else None

    def decode(self, record: RawRecord) -> Reading | Rejection:
        bad = _common(record)
        if bad is not None:
            return bad
        key = (record.can_id, bool(int(record.flags) & _EXTENDED_ID))
        frame = self._frames.get(key)
        if frame is None:
            if self._dbc is not None:
                return self._dbc.decode(record)
            return Rejection("unknown_id", f"{record.can_id:#x}")
        dlc, need, sigs = frame
        data = record.data
        if (dlc is not None and len(data) != dlc) or len(data) < need:
            return Rejection("wrong_dlc", f"id {record.can_id:#x}: {len(data)} bytes")
        values: list[float | None] = [None, None, None]  # force, position, device time
        for s in sigs:
            if s.fmt is not None:
                raw = s.fmt.unpack_from(data, s.start)[0]  # the data is long enough (need, above)
            else:
                raw = int.from_bytes(data[s.start : s.end], s.byteorder, signed=s.signed)  # type: ignore[arg-type]
            v = (raw * s.scale + s.offset) * s.factor
            if not (s.low <= v <= s.high and math.isfinite(v)):  # only then can _check find a fault
                checked = _check(v, s.field)
                if isinstance(checked, Rejection):
                    return checked
            values[s.slot] = v
        return Reading(*values)

    def decode_batch(self, batch: RecordBatch, rows: np.ndarray) -> Readings:
        """``decode`` of each of ``rows`` (indices into ``batch``), as columns."""
        out = Readings(len(rows))
        kind = batch.kind[rows]
        flags = batch.flags[rows]
        can_id = batch.can_id[rows]
        length = batch.data_length[rows]
        extended = (flags & _EXTENDED_ID) != 0
        bad = (kind != _CAN_FRAME) | ((flags & (_ERROR_FRAME | _REMOTE)) != 0)
        for k in np.flatnonzero(bad).tolist():  # rare: one record at a time, same texts
            rejection = _common(batch.record(int(rows[k])))
            assert rejection is not None
            out.rejected[k] = rejection
        known = np.zeros(len(rows), bool)
        for (frame_id, frame_ext), (dlc, need, sigs) in self._frames.items():
            mine = ~bad & (can_id == frame_id) & (extended == frame_ext)
            if not mine.any():
                continue
            known |= mine
            short = mine & (length < need)
            if dlc is not None:
                short |= mine & (length != dlc)
            for k in np.flatnonzero(short).tolist():
                out.rejected[k] = Rejection("wrong_dlc", f"id {frame_id:#x}: {int(length[k])} bytes")
            idx = np.flatnonzero(mine & ~short)
            if idx.size:
                self._signals_batch(batch, rows[idx], idx, sigs, out)
        unknown = np.flatnonzero(~bad & ~known)
        if unknown.size and self._dbc is not None:
            out.put(unknown, self._dbc.decode_batch(batch, rows[unknown]))
        else:
            for k in unknown.tolist():
                out.rejected[k] = Rejection("unknown_id", f"{int(can_id[k]):#x}")
        return out

    @staticmethod
    def _signals_batch(
        batch: RecordBatch, rows: np.ndarray, idx: np.ndarray, sigs: list[_Signal], out: Readings
    ) -> None:
        """The signals of one frame layout for ``rows`` of the batch (``idx``: their rows in ``out``)."""
        need = max((s.end for s in sigs), default=0)
        data = batch.data_matrix(rows, need)
        ok = np.ones(idx.size, bool)
        values = []
        for s in sigs:
            field_bytes = np.ascontiguousarray(data[:, s.start : s.end])
            if s.dtype is not None:
                raw = field_bytes.view(s.dtype)[:, 0].astype(np.float64)
            else:
                raw = _int_from_bytes(field_bytes, s.byteorder, s.signed)
            v = (raw * s.scale + s.offset) * s.factor
            fault = ~((s.low <= v) & (v <= s.high) & np.isfinite(v)) & ok
            for k in np.flatnonzero(fault).tolist():
                checked = _check(float(v[k]), s.field)
                if isinstance(checked, Rejection):
                    out.rejected[int(idx[k])] = checked
                    ok[k] = False
            values.append((s.slot, v))
        keep = idx[ok]
        for slot, v in values:
            out.values[keep, slot] = v[ok]
            out.present[keep, slot] = True


def _int_from_bytes(field_bytes: np.ndarray, byteorder: str, signed: bool) -> np.ndarray:
    """``int.from_bytes`` of each row (the 3-byte fields struct has no code for) as float64."""
    cols = field_bytes.astype(np.int64)
    if byteorder == "big":
        cols = cols[:, ::-1]
    n = cols.shape[1]
    value = np.zeros(cols.shape[0], np.int64)
    for b in range(n):
        value |= cols[:, b] << (8 * b)
    if signed:
        value = np.where(value >= 1 << (8 * n - 1), value - (1 << (8 * n)), value)
    return value.astype(np.float64)


class DbcDecoder:
    """Frames described by a DBC file; needs cantools (the ``dbc`` extra)."""

    def __init__(self, settings: CanSourceSettings) -> None:
        assert settings.dbc is not None
        try:
            import cantools
        except ImportError as exc:  # pragma: no cover - the extra is part of the test install
            raise RuntimeError("a dbc file needs cantools: pip install 'stemflex[dbc]'") from exc
        db = cantools.database.load_file(str(settings.dbc.file))
        if not isinstance(db, cantools.database.can.Database):
            raise ValueError(f"{settings.dbc.file} is not a CAN database (DBC)")
        self._db = db
        self._signals = {k: v for k, v in settings.dbc.signals.items() if v.role != "ignore"}
        self._lengths = {m.frame_id: m.length for m in self._db.messages}
        self._ids = set(self._lengths)

    def decode(self, record: RawRecord) -> Reading | Rejection:
        bad = _common(record)
        if bad is not None:
            return bad
        if record.can_id not in self._ids:
            return Rejection("unknown_id", f"{record.can_id:#x}")
        if len(record.data) != self._lengths[record.can_id]:
            return Rejection("wrong_dlc", f"id {record.can_id:#x}: {len(record.data)} bytes")
        try:
            decoded = self._db.decode_message(record.can_id, record.data, decode_choices=False)
        except Exception as exc:  # cantools raises several types on data it cannot take
            return Rejection("dbc_decode", str(exc)[:80])
        if not isinstance(decoded, dict):  # a container message: no signals of its own
            return Rejection("dbc_decode", f"id {record.can_id:#x}: not a signal message")
        values: dict[str, float] = {}
        for name, f in self._signals.items():
            if name not in decoded:
                continue
            try:
                raw = float(decoded[name])  # type: ignore[arg-type]  # decode_choices=False: no choice names
            except (TypeError, ValueError):
                return Rejection("number_format", name)
            v = _check((raw * f.scale + f.offset) * f.factor, f)
            if isinstance(v, Rejection):
                return v
            values[f.role] = v
        if not values:
            return Rejection("unknown_id", f"{record.can_id:#x}: no configured signal")
        return Reading(values.get("force"), values.get("position"), values.get("device_time"))

    def decode_batch(self, batch: RecordBatch, rows: np.ndarray) -> Readings:
        """``decode`` of each of ``rows``: cantools decodes one frame at a time."""
        return decode_each(self.decode, batch, rows)
