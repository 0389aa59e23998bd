"""What a source hands on: raw records as they came off the wire, and the samples decoded from them.

A raw record is stored before anything interprets it, so its binary form (``encode``/``decode``) is
the unit of the MCAP raw topics and of replay: small, fixed header, no per-record schema work.
Units: timestamps in integer nanoseconds (host monotonic and host wall clock), forces in N,
positions in mm, device times in seconds.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass


class RecordKind(enum.IntEnum):
    SERIAL_LINE = 1  # one line of a serial device, terminator stripped (bytes as received)
    CAN_FRAME = 2  # one CAN frame, data bytes as received


class CanFlags(enum.IntFlag):
    """Record flags. The first four describe CAN frames; the LINE_* ones describe serial lines."""

    NONE = 0
    EXTENDED_ID = 1
    REMOTE = 2
    ERROR_FRAME = 4
    FD = 8
    LINE_PARTIAL = 16  # the line's start or end was not seen (first line after open, cut by timeout/loss)
    LINE_OVERLONG = 32  # the line exceeded the source's maximum length and was cut into pieces


RecordFlags = CanFlags  # the same flags under a name that fits serial records too


# kind, host_mono_ns, host_wall_ns, can_id, dlc, flags, data length
_HEADER = struct.Struct("<BqqIBBH")


@dataclass(frozen=True, slots=True)
class RawRecord:
    """One record exactly as received, with the host's timestamps (ns)."""

    kind: RecordKind
    host_mono_ns: int
    host_wall_ns: int
    data: bytes
    can_id: int = 0
    dlc: int = 0
    flags: CanFlags = CanFlags.NONE

    def encode(self) -> bytes:
        return _HEADER.pack(
            self.kind, self.host_mono_ns, self.host_wall_ns, self.can_id, self.dlc, self.flags, len(self.data)
        ) + self.data

    @classmethod
    def decode(cls, blob: bytes) -> RawRecord:
        """Inverse of ``encode``; raises ValueError on a blob that is not a record."""
        if len(blob) < _HEADER.size:
            raise ValueError(f"raw record too short: {len(blob)} bytes < {_HEADER.size}")
        kind, mono, wall, can_id, dlc, flags, n = _HEADER.unpack_from(blob)
        data = blob[_HEADER.size :]
        if len(data) != n:
            raise ValueError(f"raw record data length {len(data)} != header's {n}")
        return cls(RecordKind(kind), mono, wall, bytes(data), can_id, dlc, CanFlags(flags))


class Signal(enum.StrEnum):
    FORCE = "force"  # horizontal force on the bar, N
    POSITION = "position"  # bar travel, mm


@dataclass(frozen=True, slots=True)
class Sample:
    """One calibrated value on the host timeline.

    ``t_s`` is the host monotonic time in seconds of the record that carried it (the common
    timeline; where the protocol has a device clock, the sampling time mapped onto the host clock
    by the chain's offset/drift estimate); ``device_t_s`` is the device's own clock where there is one.
    """

    signal: Signal
    value: float
    t_s: float
    device_t_s: float | None = None


@dataclass(frozen=True, slots=True)
class Rejection:
    """A record that was kept raw but not decoded, and why (a short, stable reason key)."""

    reason: str
    detail: str = ""
