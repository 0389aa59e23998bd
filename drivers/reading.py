"""What a decoder makes of one record: values in the fields' units, before calibration."""

from __future__ import annotations

from typing import NamedTuple


class Reading(NamedTuple):
    """Decoded values of one record (N, mm, s; or counts for a field in counts). None: not in it.

    Immutable like the samples made from it; a named tuple because one is made per record and
    costs half of a frozen dataclass to build.
    """

    force: float | None = None
    position: float | None = None
    device_time_s: float | None = None
