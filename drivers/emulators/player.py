"""Sample generation shared by the emulators: time base, trace, noise, drift, dropouts, garbage.

Values are computed in blocks with numpy from a seeded generator, so a run with the same settings
produces the same values (the emulator's log of what it sent is what the tests compare against).

A gated player (``PlayerConfig.gated``) holds the bar at the start of each plot (position constant,
force 0; samples still go out at the rate and the device clock runs on) until ``release()``; the bar
then travels that plot as an ungated one would, shifted in time. ``wait_travelled`` lets another
thread wait until the bar has passed a point of a plot, so whoever drives the plots (a test, a
recording) orders its commands by the bar's motion, never by the wall clock.
"""

from __future__ import annotations

import threading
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
    gated: bool = False  # hold the bar at the start of each plot until ``Player.release()``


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
        if config.gated and config.loop:
            raise ValueError("a gated player cannot loop")
        self.next_index = 0
        self._dropout_left = 0
        self._cond = threading.Condition()
        self._releases = 0  # release() calls not yet applied
        self._released = 0  # plots released so far (applied at a block's first sample)
        self._offset_s = 0.0  # motion time = sample time - offset (shifted by each hold)
        self._motion_s = -1.0  # motion time of the last sample computed (-1: none yet)

    # -- the gate -----------------------------------------------------------------------------

    def release(self) -> None:
        """Let the bar travel the next plot not yet released (gated players only): from the next
        sample on if it is holding at that plot's start, else it will not stop there."""
        if not self.config.gated:
            raise ValueError("release() needs PlayerConfig(gated=True)")
        with self._cond:
            self._releases += 1

    @property
    def released(self) -> int:
        """Plots released so far (counting one not yet reached by a sample)."""
        with self._cond:
            return self._released + self._releases

    def holding(self) -> int | None:
        """The plot at whose start the bar is held now (None: it is not held)."""
        with self._cond:
            k = self._released
            if not self.config.gated or self._releases or k >= len(self.motion.plots):
                return None
            return k if self._motion_s >= float(self.motion.start_s[k]) else None

    def wait_held(self, timeout_s: float) -> int:
        """Block until the bar is held at a plot's start; that plot (0-based). TimeoutError after
        ``timeout_s`` (a bound for a hung run)."""
        with self._cond:
            if not self._cond.wait_for(lambda: self.holding() is not None, timeout_s):
                raise TimeoutError(f"the bar was not held at a plot's start within {timeout_s:g} s")
            k = self.holding()
            assert k is not None
            return k

    def wait_travelled(self, plot: int, timeout_s: float, fraction: float = 1.0) -> None:
        """Block until the bar has travelled ``fraction`` of plot ``plot`` (0-based), i.e. a sample
        at or past that point has been computed; TimeoutError after ``timeout_s`` (a bound for a
        hung run, not a measured quantity)."""
        motion = self.motion
        if not 0 <= plot < len(motion.plots) or not 0.0 <= fraction <= 1.0:
            raise ValueError(f"no plot {plot} (of {len(motion.plots)}) or fraction {fraction} outside 0..1")
        travel_s = motion.plots[plot].trace.length_mm / float(motion.speeds[plot])
        target = float(motion.start_s[plot]) + fraction * travel_s
        with self._cond:
            if not self._cond.wait_for(lambda: self._motion_s >= target - 1e-9, timeout_s):
                raise TimeoutError(
                    f"the bar did not travel {fraction:.0%} of plot {plot} within {timeout_s:g} s "
                    f"(released {self._released + self._releases}, motion time {self._motion_s:.3f} s)"
                )

    def _motion_time(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(motion time s, held mask) of the sample times ``t``: a gated bar's time is clipped at
        the start of the first plot not released yet."""
        if not self.config.gated:
            return t, np.zeros(t.size, dtype=bool)
        start = self.motion.start_s
        with self._cond:
            while self._releases and t.size:
                k = self._released
                if k < len(start):  # the bar goes from the next sample, or never stops there
                    self._offset_s = max(self._offset_s, float(t[0]) - float(start[k]))
                self._released += 1
                self._releases -= 1
            hold = float(start[self._released]) if self._released < len(start) else np.inf
            shifted = t - self._offset_s
        return np.minimum(shifted, hold), shifted > hold

    def block(self, upto_index: int) -> Block:
        """The samples from the last block's end up to (not including) ``upto_index``."""
        c = self.config
        idx = np.arange(self.next_index, max(upto_index, self.next_index))
        self.next_index = int(idx[-1]) + 1 if idx.size else self.next_index
        t = idx / c.rate_hz
        mt, held = self._motion_time(t)
        mt = mt % self.motion.duration_s if c.loop and self.motion.duration_s > 0 else mt
        pos, force = self.motion.at(mt)
        force[held] = 0.0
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
        if n:
            with self._cond:
                self._motion_s = float(mt[-1])
                self._cond.notify_all()
        return Block(idx, t, device, pos, force, sent, garbage)

    def random_bytes(self, n: int, low: int = 0x80, high: int = 0x100) -> bytes:
        return bytes(self._rng.integers(low, high, n).astype(np.uint8).tolist())
