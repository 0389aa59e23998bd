"""Device-clock to host-clock alignment, estimated online from the records' own timestamps.

host_mono ~= device + offset + drift * device + latency, latency >= 0 and jittery. The least-delayed
records bound the offset from above, so the estimator takes the minimum of (host - device) in each
window of device time and fits a line (offset, drift) through the last windows' minima. Everything is
computed from the records, so the same records give the same times (replay is exact), however
they are cut into arrays.

A window that lies wholly inside a reception stall (the host busy: SD-card writes, CPU load) has
a minimum that is the stall's delay, not the latency floor. Such a minimum cannot be the clock: the
offset of two crystal clocks changes by their drift (<= some 100 ppm) only, so a minimum that lies
more than ``jitter_s + max_drift * distance`` above another window's minimum is a stall and is left
out of the fit (``floor_points``). Low minima are never left out: latency is >= 0.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from stemflex.drivers.calibration import previous


class ClockAlignment:
    """Maps device times (s) of one clock to the host monotonic timeline (s)."""

    def __init__(self, window_s: float = 1.0, windows: int = 30, reset_back_s: float = 0.5,
                 reset_jump_s: float = 3600.0, jitter_s: float = 0.02, max_drift: float = 1e-3) -> None:
        self.window_s = window_s
        self.jitter_s = jitter_s  # s: how far above the latency floor a window's minimum may lie
        self.max_drift = max_drift  # s/s: how fast the two clocks' offset may change (1000 ppm)
        self.reset_back_s = reset_back_s
        self.reset_jump_s = reset_jump_s
        self._points: deque[tuple[float, float]] = deque(maxlen=windows)  # (device s since epoch, min offset)
        self.resets = 0
        self.stalled_windows = 0  # window minima left out of the fit as reception stalls
        self._stalled_at: set[float] = set()  # device times of the windows now left out
        self._epoch: float | None = None
        self._last_device = 0.0
        self._last_aligned = float("-inf")
        self._win = 0
        self._win_point: tuple[float, float] | None = None
        self._sums: tuple[int, float, float, float, float] = (0, 0.0, 0.0, 0.0, 0.0)
        self.offset_s = 0.0
        self.drift = 0.0

    def reset(self) -> None:
        self._epoch = None
        self._points.clear()
        self._sums = (0, 0.0, 0.0, 0.0, 0.0)
        self._win_point = None
        self._stalled_at = set()

    def align(self, device_s: float, host_s: float) -> float:
        """The host time at which the device sampled ``device_s``; monotonic, never after ``host_s``."""
        return float(self.align_many(np.array([device_s], float), np.array([host_s], float))[0])

    def align_many(self, device_s: np.ndarray, host_s: np.ndarray) -> np.ndarray:
        """``align`` of each (device, host) pair in order, with numpy over each window of device time."""
        n = device_s.size
        if n == 0:
            return np.zeros(0)
        prev = previous(device_s, self._last_device)
        resets = (device_s < prev - self.reset_back_s) | (device_s > prev + self.reset_jump_s)
        if self._epoch is None:
            resets[0] = False
        cuts = np.flatnonzero(resets).tolist()
        out = np.empty(n)
        starts = cuts if cuts and cuts[0] == 0 else [0, *cuts]
        for a, b in zip(starts, [*starts[1:], n], strict=True):
            if resets[a]:
                self.resets += 1
                self.reset()
            self._align_segment(device_s[a:b], host_s[a:b], out[a:b])
        self._last_device = float(device_s[-1])
        clamped = np.maximum.accumulate(np.concatenate(([self._last_aligned], out)))[1:]
        self._last_aligned = float(clamped[-1])
        return clamped

    def _align_segment(self, device_s: np.ndarray, host_s: np.ndarray, out: np.ndarray) -> None:
        """Aligned times (before the monotonic clamp) of samples of one device epoch, into ``out``."""
        if self._epoch is None:
            self._epoch = float(device_s[0])
            self._win = 0
        d = device_s - self._epoch
        off = host_s - device_s
        win = np.floor_divide(d, self.window_s).astype(np.int64)
        changes = np.flatnonzero(np.diff(win)) + 1
        for a, b in zip([0, *changes.tolist()], [*changes.tolist(), d.size], strict=True):
            w = int(win[a])
            if w != self._win and self._win_point is not None:  # the window before is finished
                self._points.append(self._win_point)
                self._win_point = None
                self._sums = _sums(self._floor_points())
            self._win = w
            run_off = off[a:b]
            n, sx, sy, sxx, sxy = self._sums
            den = n * sxx - sx * sx
            if n >= 2 and den > 1e-9 * n * n:
                # line through the finished windows' minima; the current window is still filling
                slope = (n * sxy - sx * sy) / den
                intercept = (sy - slope * sx) / n
                out[a:b] = np.minimum(device_s[a:b] + intercept + slope * d[a:b], host_s[a:b])
                self.drift, self.offset_s = slope, intercept
            else:
                floor = min((p[1] for p in self._points), default=np.inf)
                if self._win_point is not None:
                    floor = min(floor, self._win_point[1])
                lowest = np.minimum(np.minimum.accumulate(run_off), floor)
                out[a:b] = np.minimum(device_s[a:b] + lowest + 0.0 * d[a:b], host_s[a:b])
                self.drift, self.offset_s = 0.0, float(lowest[-1])
            k = int(np.argmin(run_off))  # the first of the window's least-delayed samples
            if self._win_point is None or run_off[k] < self._win_point[1]:
                self._win_point = (float(d[a + k]), float(run_off[k]))

    def _floor_points(self) -> list[tuple[float, float]]:
        """The window minima the fit uses: all but those that lie higher above another one than the
        clocks' drift and the latency jitter allow (a window inside a reception stall). Compared pair
        by pair, so it does not depend on a fit (two windows are enough) nor on the order."""
        pts = list(self._points)
        xs = np.array([p[0] for p in pts])
        ys = np.array([p[1] for p in pts])
        allowed = self.jitter_s + self.max_drift * np.abs(xs[:, None] - xs[None, :])
        stalled = np.any(ys[:, None] - ys[None, :] > allowed, axis=1)
        if not stalled.any():
            self._stalled_at = set()
            return pts
        at = {float(x) for x, out in zip(xs.tolist(), stalled.tolist(), strict=True) if out}
        self.stalled_windows += len(at - self._stalled_at)  # each window once
        self._stalled_at = at
        return [p for p, out in zip(pts, stalled.tolist(), strict=True) if not out]

    def state(self) -> dict[str, float | int]:
        """JSON-able current estimate: offset (s, host - device at the epoch), drift (ppm), resets."""
        return {"offset_s": self.offset_s, "drift_ppm": self.drift * 1e6, "resets": self.resets,
                "epoch_device_s": self._epoch if self._epoch is not None else 0.0}


def _sums(points: list[tuple[float, float]]) -> tuple[int, float, float, float, float]:
    return (
        len(points),
        sum(p[0] for p in points),
        sum(p[1] for p in points),
        sum(p[0] * p[0] for p in points),
        sum(p[0] * p[1] for p in points),
    )
