"""Sample generation shared by the emulators: time base, trace, noise, drift, dropouts, garbage.

Values are computed in blocks with numpy from a seeded generator, so a run with the same settings
produces the same values (the emulator's log of what it sent is what the tests compare against).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from stemflex.drivers.emulators.trace import Motion, PlotRun, Trace


@dataclass(frozen=True)
class PlayerConfig:
    """How an emulator plays its traces. Units: Hz, mm/s, N, s, ppm; rates are probabilities per sample."""

    rate_hz: float = 500.0
    speed_mm_s: float = 500.0
    pause_s: float = 1.0  # bar standing still before each plot
    noise_n: float = 0.0  # standard deviation of the force noise
    force_zero_n: float = 0.0  # load-cell zero offset (what tare removes)
    force_drift_n_per_s: float = 0.0  # zero drift of the load cell
    clock_drift_ppm: float = 0.0  # the device clock runs fast by this much
    dropout_rate: float = 0.0  # chance that a sample starts a dropout (nothing sent)
    dropout_len: int = 20  # samples per dropout
    garbage_rate: float = 0.0  # chance that a garbage record is sent after a sample
    garbage_kinds: tuple[str, ...] = ()  # empty: every kind the emulator knows
    seed: int = 1
    loop: bool = False  # start the plots over after the last one


@dataclass
class Block:
    """Samples due in one tick: index, true time, device time, position, force, sent mask, garbage."""

    index: np.ndarray
    t_s: np.ndarray
    device_s: np.ndarray
    position_mm: np.ndarray
    force_n: np.ndarray
    sent: np.ndarray
    garbage: list[tuple[int, str]] = field(default_factory=list)  # (sample position in block, kind)


class Player:
    """Computes the samples of a run: sample n is taken at n / rate_hz seconds after the start."""

    def __init__(
        self, plots: Sequence[Trace | PlotRun], config: PlayerConfig, garbage_kinds: Sequence[str]
    ) -> None:
        if config.rate_hz <= 0:
            raise ValueError("rate must be > 0 Hz")
        self.config = config
        self.motion = Motion(plots, config.speed_mm_s, config.pause_s)
        self._rng = np.random.default_rng(config.seed)
        self.kinds = tuple(config.garbage_kinds) or tuple(garbage_kinds)
        unknown = set(self.kinds) - set(garbage_kinds)
        if unknown:
            raise ValueError(f"unknown garbage kinds {sorted(unknown)}: choose from {sorted(garbage_kinds)}")
        self.next_index = 0
        self._dropout_left = 0

    def block(self, upto_index: int) -> Block:
        """The samples from the last block's end up to (not including) ``upto_index``."""
        c = self.config
        idx = np.arange(self.next_index, max(upto_index, self.next_index))
        self.next_index = int(idx[-1]) + 1 if idx.size else self.next_index
        t = idx / c.rate_hz
        mt = t % self.motion.duration_s if c.loop and self.motion.duration_s > 0 else t
        pos, force = self.motion.at(mt)
        if c.loop and self.motion.duration_s > 0:
            pos = pos + np.floor(t / self.motion.duration_s) * self.motion.total_mm
        n = idx.size
        force = force + c.force_zero_n + c.force_drift_n_per_s * t
        if c.noise_n > 0:
            force = force + self._rng.normal(0.0, c.noise_n, n)
        sent = np.ones(n, dtype=bool)
        if c.dropout_rate > 0 and n:
            starts = self._rng.random(n) < c.dropout_rate
            for i in range(n):
                if self._dropout_left > 0:
                    sent[i] = False
                    self._dropout_left -= 1
                elif starts[i]:
                    sent[i] = False
                    self._dropout_left = c.dropout_len - 1
        garbage: list[tuple[int, str]] = []
        if c.garbage_rate > 0 and n and self.kinds:
            hits = np.nonzero(self._rng.random(n) < c.garbage_rate)[0]
            picks = self._rng.integers(0, len(self.kinds), hits.size)
            garbage = [(int(i), self.kinds[int(k)]) for i, k in zip(hits, picks, strict=True)]
        device = t * (1.0 + c.clock_drift_ppm * 1e-6)
        return Block(idx, t, device, pos, force, sent, garbage)

    def random_bytes(self, n: int, low: int = 0x80, high: int = 0x100) -> bytes:
        return bytes(self._rng.integers(low, high, n).astype(np.uint8).tolist())
