"""Helpers shared by the MCAP tests (no tests here): real records, a tmpfs when we may mount one."""

from __future__ import annotations

import contextlib
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

from stemflex.drivers.records import RawRecord, RecordKind


def can_record(i: int, t0_ns: int = 0, can_id: int = 0x101) -> RawRecord:
    """A CAN frame whose data encodes its index i (so order and loss can be checked)."""
    return RawRecord(
        RecordKind.CAN_FRAME, t0_ns + i * 250_000, 1_700_000_000_000_000_000 + i * 250_000,
        i.to_bytes(8, "little"), can_id, 8,
    )


def serial_record(i: int, t0_ns: int = 0) -> RawRecord:
    line = f"{i / 100:.2f}|{(i % 50) / 10:.3f}|{i * 2}".encode()
    t = i * 2_000_000
    return RawRecord(RecordKind.SERIAL_LINE, t0_ns + t, 1_700_000_000_000_000_000 + t, line)


def now_record(i: int) -> RawRecord:
    """A record stamped with the real monotonic clock now (for cadence and crash tests)."""
    data = i.to_bytes(8, "little")
    return RawRecord(RecordKind.CAN_FRAME, time.monotonic_ns(), time.time_ns(), data, 0x200, 8)


@contextlib.contextmanager
def small_tmpfs(path: Path, size_bytes: int) -> Iterator[bool]:
    """Mount a tmpfs of ``size_bytes`` on ``path``; yields False (plain folder) where mounting is not
    allowed, and the caller then simulates a small disk through the settings instead."""
    path.mkdir(parents=True, exist_ok=True)
    ok = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size_bytes}", "tmpfs", str(path)], capture_output=True
    ).returncode == 0
    try:
        yield ok
    finally:
        if ok:
            subprocess.run(["umount", "-l", str(path)], capture_output=True)
