"""The open plot: its geometry, its samples as Fx(x), and the automatic end once the bar stands still.

Deterministic: every time comes from the samples and events (host monotonic s / ns), never a clock.
Samples are kept in growable float arrays (``array('d')``): 8 bytes a value, no per-sample objects.
"""

from __future__ import annotations

from array import array
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from stemflex.config.processing import PlotSettings


@dataclass(frozen=True)
class PlotGeometry:
    """A plot's stems: length l, bar height h, spacing s (mm) and the stem count t (None: unknown)."""

    length_mm: float
    height_mm: float
    spacing_mm: float
    beams: int | None

    @classmethod
    def resolve(cls, defaults: PlotSettings, overrides: Mapping[str, float | int]) -> PlotGeometry:
        beams = overrides.get("beams", defaults.beams)
        return cls(
            float(overrides.get("length_mm", defaults.length_mm)),
            float(overrides.get("height_mm", defaults.height_mm)),
            float(overrides.get("spacing_mm", defaults.spacing_mm)),
            None if beams is None else int(beams),
        )

    def problem(self) -> str:
        """Why the geometry cannot be solved ("" when it can)."""
        if not (self.length_mm > 0 and self.height_mm > 0 and self.spacing_mm > 0):
            return "length, height and spacing must be positive"
        if self.height_mm >= self.length_mm:
            return f"bar height {self.height_mm} mm is not below the stem length {self.length_mm} mm"
        return ""


@dataclass
class FinishedPlot:
    """A plot that has ended: what plot_result needs to compute a row."""

    plot_id: str
    geometry: PlotGeometry
    extra: dict[str, str]
    start_mono_ns: int
    start_wall_ns: int
    end_mono_ns: int
    end_wall_ns: int
    end_reason: str
    force_t_s: np.ndarray
    force_n: np.ndarray
    position_t_s: np.ndarray
    position_mm: np.ndarray
    gaps: int = 0
    rejections: dict[str, int] = field(default_factory=dict)  # rejected records by reason
    saturated: int = 0  # force values the decoder refused as out of its range
    tares: int = 0

    def position_at_force(self) -> np.ndarray:
        """Bar travel (mm) at each force sample, linear between position samples (held at the ends)."""
        if self.position_t_s.size == 0:
            return np.full(self.force_t_s.size, np.nan)
        t, x = self.position_t_s, self.position_mm
        if t.size > 1 and np.any(np.diff(t) < 0):  # interp needs rising times (a device clock reset)
            order = np.argsort(t, kind="stable")
            t, x = t[order], x[order]
        return np.interp(self.force_t_s, t, x)


class OpenPlot:
    """The plot being measured. ``add_position`` reports when the bar has stood still long enough."""

    def __init__(
        self,
        plot_id: str,
        geometry: PlotGeometry,
        extra: Mapping[str, str],
        start_mono_ns: int,
        start_wall_ns: int,
        settings: PlotSettings,
        last_position: tuple[float, float] | None = None,
    ) -> None:
        self.plot_id = plot_id
        self.geometry = geometry
        self.extra = dict(extra)
        self.start_mono_ns = start_mono_ns
        self.start_wall_ns = start_wall_ns
        self._settings = settings
        self._force_t = array("d")
        self._force = array("d")
        self._pos_t = array("d")
        self._pos = array("d")
        self.gaps = 0
        self.rejections: dict[str, int] = {}
        self.saturated = 0
        self.tares = 0
        self._start_x: float | None = None
        self._anchor: tuple[float, float] | None = None  # (t_s, x_mm) of the last motion
        self.moved = False
        if last_position is not None:  # the bar's position when the plot started
            self.add_position(*last_position)

    @property
    def force_samples(self) -> int:
        return len(self._force)

    @property
    def position_samples(self) -> int:
        return len(self._pos)

    def add_rejection(self, reason: str, detail: str) -> None:
        self.rejections[reason] = self.rejections.get(reason, 0) + 1
        if reason == "out_of_range" and detail.startswith("force"):
            self.saturated += 1

    def add_force(self, t_s: float, force_n: float) -> bool:
        """Record a force; True once the plot has been open longer than ``max_plot_s``."""
        self._force_t.append(t_s)
        self._force.append(force_n)
        limit = self._settings.max_plot_s
        return limit > 0 and t_s * 1e9 - self.start_mono_ns > limit * 1e9

    def add_position(self, t_s: float, position_mm: float) -> float | None:
        """Record a position; returns the time (s) of the last motion once the bar has stood still
        for ``idle_end_s`` after moving at least ``min_travel_mm`` in this plot, else None."""
        self._pos_t.append(t_s)
        self._pos.append(position_mm)
        if self._anchor is None:
            self._start_x = position_mm
            self._anchor = (t_s, position_mm)
            return None
        if abs(position_mm - self._anchor[1]) > self._settings.idle_travel_mm:
            self._anchor = (t_s, position_mm)
            if self._start_x is not None and abs(position_mm - self._start_x) >= self._settings.min_travel_mm:
                self.moved = True
            return None
        idle = self._settings.idle_end_s
        if idle > 0 and self.moved and t_s - self._anchor[0] >= idle:
            return self._anchor[0]
        return None

    def finish(
        self, end_mono_ns: int, end_wall_ns: int, reason: str, until_t_s: float | None = None
    ) -> FinishedPlot:
        """The finished plot; samples after ``until_t_s`` (the bar standing still) are left out."""
        ft = np.frombuffer(self._force_t, dtype=float).copy()
        fv = np.frombuffer(self._force, dtype=float).copy()
        pt = np.frombuffer(self._pos_t, dtype=float).copy()
        pv = np.frombuffer(self._pos, dtype=float).copy()
        if until_t_s is not None:
            keep = ft <= until_t_s
            ft, fv = ft[keep], fv[keep]
            keep = pt <= until_t_s
            pt, pv = pt[keep], pv[keep]
        return FinishedPlot(
            self.plot_id,
            self.geometry,
            self.extra,
            self.start_mono_ns,
            self.start_wall_ns,
            end_mono_ns,
            end_wall_ns,
            reason,
            ft,
            fv,
            pt,
            pv,
            gaps=self.gaps,
            rejections=dict(self.rejections),
            saturated=self.saturated,
            tares=self.tares,
        )
