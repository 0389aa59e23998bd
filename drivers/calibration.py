"""Host-side calibration of decoded values: counter unwrapping, encoder resets, tare.

Each piece keeps only state derived from the values it was given, so the signal chain stays a
deterministic function of the records (and of the points in the stream where tare was asked for).
Each takes its values in arrays (``*_many``) and gives the same numbers however the stream is cut
into arrays; the one-value methods are the same code on an array of one.
"""

from __future__ import annotations

from collections import deque

import numpy as np


def previous(values: np.ndarray, last: float | None) -> np.ndarray:
    """Each value's predecessor in the stream: ``last`` (the value before this array) for the first,
    the first itself when there was none (a step of zero)."""
    prev = np.empty(values.size)
    prev[1:] = values[:-1]
    if values.size:
        prev[0] = values[0] if last is None else last
    return prev


class Unwrapper:
    """Undoes the wrap-around of a counter of period ``modulus`` (same unit as the values)."""

    def __init__(self, modulus: float) -> None:
        self.modulus = modulus
        self._last: float | None = None
        self._turns = 0

    def unwrap(self, value: float) -> float:
        return float(self.unwrap_many(np.array([value]))[0])

    def unwrap_many(self, values: np.ndarray) -> np.ndarray:
        """The continuous values: a step of more than half the modulus is a wrap."""
        if values.size == 0:
            return values.astype(float)
        step = values - previous(values, self._last)
        half = self.modulus / 2
        turns = self._turns + np.cumsum((step < -half).astype(np.int64) - (step > half))
        self._last = float(values[-1])
        self._turns = int(turns[-1])
        return values + turns * self.modulus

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

    def _is_reset(self, last: np.ndarray, raw: np.ndarray) -> np.ndarray:
        if self.modulus_mm is None:
            return np.abs(raw) < np.abs(last) - self.max_step_mm
        edge = 2 * self.max_step_mm
        far = (edge < last) & (last < self.modulus_mm - edge)
        return far & ((raw <= self.max_step_mm) | (raw >= self.modulus_mm - self.max_step_mm))

    def update(self, raw_mm: float) -> float:
        """Raw position (mm, possibly wrapped) -> continuous position (mm) since the last reset."""
        return float(self.update_many(np.array([raw_mm], float))[0])

    def update_many(self, raw_mm: np.ndarray) -> np.ndarray:
        """``update`` of each value, in order."""
        if raw_mm.size == 0:
            return raw_mm.astype(float)
        resets = self._is_reset(previous(raw_mm, self._last_raw), raw_mm)
        if self._last_raw is None:
            resets[0] = False
        self._last_raw = float(raw_mm[-1])
        cuts = np.flatnonzero(resets).tolist()
        self.resets += len(cuts)
        if self._unwrap is None:
            return raw_mm.copy()
        parts = []
        starts = cuts if cuts and cuts[0] == 0 else [0, *cuts]
        for a, b in zip(starts, [*starts[1:], raw_mm.size], strict=True):
            if resets[a]:
                self._unwrap.restart()
            parts.append(self._unwrap.unwrap_many(raw_mm[a:b]))
        return np.concatenate(parts)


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
        return self.observe_many(np.array([value], float)) is not None

    def observe_many(self, values: np.ndarray) -> int | None:
        """Note decoded forces in order; the index of the one that completed a pending tare, if any
        (a tare completes at most once: only ``request`` makes one pending again)."""
        if values.size == 0:
            return None
        self._recent.extend(values[-self.samples :].tolist())
        if not self.pending:
            return None
        need = self.samples - len(self._collect)
        self._collect.extend(values[:need].tolist())
        if len(self._collect) < self.samples:
            return None
        self._set(self._collect)
        return need - 1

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
