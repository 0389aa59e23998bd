"""Until the daemon has seen the bar stand at a place: how a client that moves the bar (a test, the
virtual field's recorder) knows that every sample the device sent before has been logged and
processed, whatever the load (the pipeline takes a source's records in order).

The client reads the daemon's status (the control socket's JSON, `stemflex status --json`) and
counts the positions the pipeline has taken since the first one at the place; timeouts are bounds
for a hung run, never a measured quantity.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

STANDING_SAMPLES = 5  # positions the daemon must have taken at a place to call the bar standing there


def wait_bar_seen(
    status: Callable[[], Mapping[str, Any]], position_mm: float, tolerance_mm: float, timeout_s: float,
    *, beyond: bool = False,
) -> None:
    """Until the pipeline has taken STANDING_SAMPLES more positions after one within tolerance_mm of
    position_mm (the device's frame, mm; beyond: or past it). `status()` is the daemon's status. The
    tolerance lets a sample just before the bar stopped, which prints the same, count as the first."""
    deadline = time.monotonic() + timeout_s
    first: int | None = None
    pipeline: Mapping[str, Any] = {}
    while time.monotonic() < deadline:
        pipeline = status()["pipeline"]
        seen, count = pipeline.get("position_mm"), int(pipeline["samples"]["position"])
        off = None if seen is None else float(seen) - position_mm
        if off is not None and (abs(off) <= tolerance_mm or (beyond and off > 0)):
            first = count if first is None else first
            if count - first >= STANDING_SAMPLES:
                return
        else:
            first = None
        time.sleep(0.02)
    raise TimeoutError(
        f"the daemon did not see the bar at {position_mm:.3f} mm within {timeout_s:g} s "
        f"(last seen {pipeline.get('position_mm')})"
    )
