"""Frames of the "can" profile (``stemflex.config.sources.CAN_*``), and malformed ones for garbage.

Load cell: id 0x101, int32 LE force in mN, uint32 LE device time in us. Encoder: id 0x102, uint16 LE
counts (wrapping), 2 spare bytes, uint32 LE device time in us. Both DLC 8.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from stemflex.config.sources import (
    CAN_ENCODER_COUNTS_PER_MM,
    CAN_ENCODER_ID,
    CAN_FORCE_ID,
    CAN_FORCE_MN_PER_LSB,
)


@dataclass(frozen=True, slots=True)
class Frame:
    """A frame an emulator puts on the bus."""

    can_id: int
    data: bytes
    remote: bool = False
    error: bool = False


_FORCE = struct.Struct("<iI")
_ENCODER = struct.Struct("<HxxI")

# garbage kind -> the rejection reason the "can" profile gives it
CAN_GARBAGE = {
    "unknown_id": "unknown_id",  # a frame of another node on the bus
    "wrong_dlc": "wrong_dlc",  # a load-cell frame with 4 data bytes
    "out_of_range": "out_of_range",  # a force beyond the load cell's range
    "remote": "remote_frame",  # a remote-transmission request
}
VIRTUAL_GARBAGE = {**CAN_GARBAGE, "error_frame": "error_frame"}  # slcan cannot carry error frames


def force_lsb(force_n: float) -> int:
    """The load-cell frame's integer for a force in N (rounded to 1 mN)."""
    return round(force_n * 1000.0 / CAN_FORCE_MN_PER_LSB)


def encoder_counts(position_mm: float) -> int:
    """The encoder's counter for a position in mm (floored to a count, wrapped to 16 bits)."""
    return int(np.floor(position_mm * CAN_ENCODER_COUNTS_PER_MM)) & 0xFFFF


def force_frame(force_n: float, time_us: int) -> Frame:
    lsb = max(-(2**31), min(2**31 - 1, force_lsb(force_n)))
    return Frame(CAN_FORCE_ID, _FORCE.pack(lsb, time_us & 0xFFFFFFFF))


def encoder_frame(position_mm: float, time_us: int) -> Frame:
    return Frame(CAN_ENCODER_ID, _ENCODER.pack(encoder_counts(position_mm), time_us & 0xFFFFFFFF))


def garbage_frame(kind: str, time_us: int) -> Frame:
    """A malformed frame of this kind (see CAN_GARBAGE / VIRTUAL_GARBAGE)."""
    if kind == "unknown_id":
        return Frame(0x3F0, bytes(range(8)))
    if kind == "wrong_dlc":
        return Frame(CAN_FORCE_ID, b"\x01\x02\x03\x04")
    if kind == "out_of_range":
        return Frame(CAN_FORCE_ID, _FORCE.pack(900_000, time_us & 0xFFFFFFFF))
    if kind == "remote":
        return Frame(CAN_FORCE_ID, b"", remote=True)
    if kind == "error_frame":
        return Frame(0x20000004, bytes(8), error=True)  # controller problem: bus error flags
    raise ValueError(kind)
