"""Device-clock to host-clock alignment, estimated online from the records' own timestamps.

host_mono ~= device + offset + drift * device + latency, latency >= 0 and jittery. The least-delayed
records bound the offset from above, so the estimator takes the minimum of (host - device) in each
window of device time and fits a line (offset, drift) through the last windows' minima. Everything is
computed from the records, so the same records give the same times (replay is exact).
"""

from __future__ import annotations

from collections import deque


class ClockAlignment:
    """Maps device times (s) of one clock to the host monotonic timeline (s)."""

    def __init__(self, window_s: float = 1.0, windows: int = 30, reset_back_s: float = 0.5,
                 reset_jump_s: float = 3600.0) -> None:
        self.window_s = window_s
        self.reset_back_s = reset_back_s
        self.reset_jump_s = reset_jump_s
        self._points: deque[tuple[float, float]] = deque(maxlen=windows)  # (device s since epoch, min offset)
        self.resets = 0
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

    def align(self, device_s: float, host_s: float) -> float:
        """The host time at which the device sampled ``device_s``; monotonic, never after ``host_s``."""
        last = self._last_device
        back, jump = device_s < last - self.reset_back_s, device_s > last + self.reset_jump_s
        if self._epoch is not None and (back or jump):
            self.resets += 1
            self.reset()
        if self._epoch is None:
            self._epoch = device_s
            self._win = 0
        self._last_device = device_s
        d = device_s - self._epoch
        off = host_s - device_s
        win = int(d // self.window_s)
        finished = False
        if win != self._win and self._win_point is not None:
            self._points.append(self._win_point)
            self._win_point = None
            finished = True
        self._win = win
        if self._win_point is None or off < self._win_point[1]:
            self._win_point = (d, off)
        if finished:
            self._sums = _sums(self._points)
        n, sx, sy, sxx, sxy = self._sums
        den = n * sxx - sx * sx
        if n >= 2 and den > 1e-9 * n * n:
            # line through the finished windows' minima; the current window is still filling
            b = (n * sxy - sx * sy) / den
            a = (sy - b * sx) / n
        else:
            b, a = 0.0, min([self._win_point[1], *(p[1] for p in self._points)])
        self.drift = b
        self.offset_s = a
        aligned = min(device_s + a + b * d, host_s)
        if aligned < self._last_aligned:
            aligned = self._last_aligned
        self._last_aligned = aligned
        return aligned

    def state(self) -> dict[str, float | int]:
        """JSON-able current estimate: offset (s, host - device at the epoch), drift (ppm), resets."""
        return {"offset_s": self.offset_s, "drift_ppm": self.drift * 1e6, "resets": self.resets,
                "epoch_device_s": self._epoch if self._epoch is not None else 0.0}


def _sums(points: deque[tuple[float, float]]) -> tuple[int, float, float, float, float]:
    return (
        len(points),
        sum(p[0] for p in points),
        sum(p[1] for p in points),
        sum(p[0] * p[0] for p in points),
        sum(p[0] * p[1] for p in points),
    )
