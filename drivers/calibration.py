"""Host-side calibration of decoded values: counter unwrapping, encoder resets, tare.

Each piece keeps only state derived from the values it was given, so the signal chain stays a
deterministic function of the records (and of the points in the stream where tare was asked for).
"""

from __future__ import annotations

from collections import deque


class Unwrapper:
    """Undoes the wrap-around of a counter of period ``modulus`` (same unit as the values)."""

    def __init__(self, modulus: float) -> None:
        self.modulus = modulus
        self._last: float | None = None
        self._turns = 0

    def unwrap(self, value: float) -> float:
        if self._last is not None:
            step = value - self._last
            if step > self.modulus / 2:
                self._turns -= 1
            elif step < -self.modulus / 2:
                self._turns += 1
        self._last = value
        return value + self._turns * self.modulus

    def restart(self) -> None:
        self._last = None
        self._turns = 0


class PositionTracker:
    """Bar position in mm: unwraps a wrapping counter and detects encoder resets.

    A reset (device rebooted, counter cleared by a stop command) is a jump back toward 0 by more than
    ``max_step_mm``, a distance the bar cannot travel between two samples. For a wrapping counter a
    jump is a wrap unless it lands within ``max_step_mm`` of 0 from a value far from both ends.
    """

    def __init__(self, modulus_mm: float | None, max_step_mm: float) -> None:
        self._unwrap = Unwrapper(modulus_mm) if modulus_mm else None
        self.modulus_mm = modulus_mm
        self.max_step_mm = max_step_mm
        self._last_raw: float | None = None
        self.resets = 0

    def _is_reset(self, last: float, raw: float) -> bool:
        if self.modulus_mm is None:
            return abs(raw) < abs(last) - self.max_step_mm
        edge = 2 * self.max_step_mm
        far = edge < last < self.modulus_mm - edge
        return far and (raw <= self.max_step_mm or raw >= self.modulus_mm - self.max_step_mm)

    def update(self, raw_mm: float) -> float:
        """Raw position (mm, possibly wrapped) -> continuous position (mm) since the last reset."""
        last = self._last_raw
        self._last_raw = raw_mm
        if last is not None and self._is_reset(last, raw_mm):
            self.resets += 1
            if self._unwrap is not None:
                self._unwrap.restart()
        return self._unwrap.unwrap(raw_mm) if self._unwrap is not None else raw_mm


class ForceTare:
    """Zero offset of a load cell (in the decoded unit): at start from the first N samples, on command
    from the last N samples seen (or, when none were seen yet, from the next N)."""

    def __init__(self, samples: int, at_start: bool) -> None:
        self.samples = samples
        self.value = 0.0
        self.used = 0
        self.pending = at_start
        self.applied = 0
        self._recent: deque[float] = deque(maxlen=samples)
        self._collect: list[float] = []

    def observe(self, value: float) -> bool:
        """Note one decoded force; True when a pending tare has just been completed by it."""
        self._recent.append(value)
        if not self.pending:
            return False
        self._collect.append(value)
        if len(self._collect) < self.samples:
            return False
        self._set(self._collect)
        return True

    def request(self) -> bool:
        """Tare now from the recent samples; False if there are none (then the next N are used)."""
        if self._recent:
            self._set(list(self._recent))
            return True
        self.pending = True
        self._collect = []
        return False

    def _set(self, values: list[float]) -> None:
        self.value = sum(values) / len(values)
        self.used = len(values)
        self.pending = False
        self.applied += 1
        self._collect = []
