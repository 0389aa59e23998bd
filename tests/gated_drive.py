"""Drives live plots by the bar's motion, never by the wall clock: the emulators' gated bar
(``PlayerConfig(gated=True)``) stands at each plot's start until the test releases it, and the test
waits until the daemon has seen the bar stand at the plot's end before it ends the plot. A busy
machine then makes a run slower, never different.

Timeouts here are bounds for a hung run (``HUNG_S``), never a measured quantity.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from stemflex.daemon.service.control_socket import request

HUNG_S = 60.0
STANDING_SAMPLES = 5  # positions the daemon must have taken at a place to call the bar standing there


def daemon_status(socket: Path | str, timeout_s: float = HUNG_S) -> dict[str, Any]:
    """The daemon's status (the control socket's JSON, as `stemflex status --json` prints it)."""
    return request(socket, "status", timeout_s=timeout_s)


def wait_daemon_sees(
    socket: Path | str, position_mm: float, tolerance_mm: float, timeout_s: float = HUNG_S,
    *, beyond: bool = False,
) -> None:
    """Until the daemon's pipeline has taken ``STANDING_SAMPLES`` more positions after one within
    ``tolerance_mm`` of ``position_mm`` (the device's frame, mm; ``beyond``: or past it). Called
    while the bar stands there, so every sample the device sent before has been logged and
    processed by then (the pipeline takes a source's records in order); the tolerance lets a
    sample just before the bar stopped, which prints the same, count as the first."""
    deadline = time.monotonic() + timeout_s
    first: int | None = None
    pipeline: dict[str, Any] = {}
    while time.monotonic() < deadline:
        pipeline = daemon_status(socket)["pipeline"]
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


def device_position_mm(emulator: Any, bar_mm: float) -> float:
    """What the device reports for the bar at ``bar_mm`` (SOCEM: from its encoder's zero)."""
    return bar_mm - float(getattr(emulator, "encoder_zero_mm", 0.0))


def plot_start_mm(emulator: Any, plot: int) -> float:
    """Where the bar stands (player frame, mm) while held at the start of plot ``plot`` (0-based)."""
    return float(emulator.player.motion.begin_mm[plot])


def plot_end_mm(emulator: Any, plot: int) -> float:
    motion = emulator.player.motion
    return float(motion.begin_mm[plot] + motion.plots[plot].trace.length_mm)


def wait_held(socket: Path | str, emulator: Any, plot: int, resolution_mm: float) -> None:
    """Until the daemon sees the bar standing at plot ``plot``'s start (its records flow)."""
    at = device_position_mm(emulator, plot_start_mm(emulator, plot))
    wait_daemon_sees(socket, at, resolution_mm + 1e-6)


def travel(
    socket: Path | str, emulator: Any, plot: int, resolution_mm: float, timeout_s: float = HUNG_S
) -> None:
    """Release the bar into plot ``plot``, wait until it has travelled it and until the daemon has
    seen it standing at the plot's end (``resolution_mm``: the device's position step, by which its
    report may differ from the bar: rounded or cut)."""
    player = emulator.player
    player.release()
    player.wait_travelled(plot, timeout_s)
    end = device_position_mm(emulator, plot_end_mm(emulator, plot))
    wait_daemon_sees(socket, end, resolution_mm + 1e-6, timeout_s)
