"""What a decoder makes of one record: values in the fields' units, before calibration."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Reading:
    """Decoded values of one record (N, mm, s; or counts for a field in counts). None: not in it."""

    force: float | None = None
    position: float | None = None
    device_time_s: float | None = None
