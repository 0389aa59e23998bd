"""Drives live plots by the bar's motion, never by the wall clock: the emulators' gated bar
(``PlayerConfig(gated=True)``) stands at each plot's start until the test releases it, and the test
waits until the daemon has seen the bar stand at the plot's end before it ends the plot. A busy
machine then makes a run slower, never different.

Timeouts here are bounds for a hung run (``HUNG_S``), never a measured quantity.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from stemflex.daemon.service.bar_seen import wait_bar_seen
from stemflex.daemon.service.control_socket import request

HUNG_S = 60.0


def daemon_status(socket: Path | str, timeout_s: float = HUNG_S) -> dict[str, Any]:
    """The daemon's status (the control socket's JSON, as `stemflex status --json` prints it)."""
    return request(socket, "status", timeout_s=timeout_s)


def wait_daemon_sees(
    socket: Path | str, position_mm: float, tolerance_mm: float, timeout_s: float = HUNG_S,
    *, beyond: bool = False,
) -> None:
    """Until the daemon's pipeline has seen the bar stand at ``position_mm`` (device frame, mm):
    `stemflex.daemon.service.bar_seen.wait_bar_seen` over this socket."""
    wait_bar_seen(lambda: daemon_status(socket), position_mm, tolerance_mm, timeout_s, beyond=beyond)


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
