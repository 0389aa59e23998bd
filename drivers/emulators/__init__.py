"""Fake devices for tests, demos and bench work: the SOCEM Arduino and an SLCAN adapter on ptys, and
the same CAN frames on a python-can ``virtual`` bus, all driven by force/position traces."""

from stemflex.drivers.emulators.player import Player, PlayerConfig
from stemflex.drivers.emulators.trace import PlotRun, Trace

__all__ = ["Player", "PlayerConfig", "PlotRun", "Trace"]
