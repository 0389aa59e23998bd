"""The open plot: its geometry, its samples as Fx(x), and the automatic end once the bar stands still.

Deterministic: every time comes from the samples and events (host monotonic s / ns), never a clock.
Samples are kept in growable float arrays (``array('d')``): 8 bytes a value, no per-sample objects.
"""

from __future__ import annotations

from array import array
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from stemflex.config.bounds import ATTEMPT_KEY, FIT_KEY, LOAD_KEYS
from stemflex.config.processing import PlotSettings
from stemflex.solver.loads import StemLoads

# the free-bar force of a plot (its zero) is a robust mean (`robust_zero`) of the last ZERO_WINDOW
# force samples of the bar's stand before it first moves in the plot, those before the plot's start
# included (the pipeline hands them over): a sample count anchored at the motion, so a start a few
# records later (a real-time replay at any rate) reads the same samples; at least ZERO_MIN_SAMPLES,
# else None. 400 samples: at a wheat row's 0.02 N of noise the zero of 100 (a median) was 0.0025 N
# off (1 % of a 0.25 N peak, as much as the rest of the reading); 400 lag a drift of 0.01 N/s by
# 0.2-0.4 s (0.002-0.004 N) at 500-1000 samples/s.
ZERO_WINDOW = 400
ZERO_MIN_SAMPLES = 10
ZERO_BAND = 4.0  # samples this many robust sigmas off the median are not the free bar's (a touch)


def robust_zero(force_n: np.ndarray) -> float:
    """The mean of the samples within ZERO_BAND robust sigmas (MAD) of their median, N: the mean's
    standard error (sigma / sqrt(n)), not the median's (1.25 times that), and a touch of the bar
    against a stem does not move it."""
    median = float(np.median(force_n))
    sigma = 1.482602218505602 * float(np.median(np.abs(force_n - median)))
    kept = force_n[np.abs(force_n - median) <= ZERO_BAND * sigma]
    return float(np.mean(kept)) if kept.size else median


@dataclass(frozen=True)
class PlotGeometry:
    """A plot's stems: length l, bar height h, spacing s (mm) and the stem count t (None: unknown)."""

    length_mm: float
    height_mm: float
    spacing_mm: float
    stems: int | None

    @classmethod
    def resolve(cls, defaults: PlotSettings, overrides: Mapping[str, float | int]) -> PlotGeometry:
        stems = overrides.get("beams", defaults.stems)
        return cls(
            float(overrides.get("length_mm", defaults.length_mm)),
            float(overrides.get("height_mm", defaults.height_mm)),
            float(overrides.get("spacing_mm", defaults.spacing_mm)),
            None if stems is None else int(stems),
        )

    def problem(self) -> str:
        """Why the geometry cannot be solved ("" when it can)."""
        if not (self.length_mm > 0 and self.height_mm > 0 and self.spacing_mm > 0):
            return "length, height and spacing must be positive"
        if self.height_mm >= self.length_mm:
            return f"bar height {self.height_mm} mm is not below the stem length {self.length_mm} mm"
        return ""


def plot_loads(defaults: PlotSettings, overrides: Mapping[str, float | int]) -> StemLoads:
    """What the plot's stems carry (g per stem, a friction coefficient): its start's values, else
    the settings' ``plots.head_mass_g`` / ``stem_mass_g`` / ``bar_friction``."""
    values = {key: float(overrides.get(key, getattr(defaults, key))) for key in LOAD_KEYS}
    return StemLoads(**values)


def plot_friction_fit(overrides: Mapping[str, float | int]) -> bool | None:
    """The plot's own ``bar_friction_fit`` (its start, plan or a replay's override), None: the
    settings' ``plots.bar_friction_fit``."""
    value = overrides.get(FIT_KEY)
    return None if value is None else bool(value)


def fits_friction(own: bool | None, default: bool) -> bool:
    """A plot's own ``bar_friction_fit`` where it has one, else the settings' ``default``."""
    return default if own is None else own


def plot_attempt(overrides: Mapping[str, float | int]) -> int:
    """The measure of the plot id this start is: 1, or a named re-measure's count."""
    return int(overrides.get(ATTEMPT_KEY, 1))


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
    zero_offset_n: float | None = None  # the free-bar force before the bar moved (None: unknown)
    loads: StemLoads = field(default_factory=StemLoads)
    attempt: int = 1  # 1, or the count of a named re-measure of the plot id
    friction_fit: bool | None = None  # the plot's own bar_friction_fit (None: the settings')

    def fits_friction(self, default: bool) -> bool:
        """Whether this plot's bar friction is fitted to its trace (``default``: plots.bar_friction_fit)."""
        return fits_friction(self.friction_fit, default)

    def position_at_force(self) -> np.ndarray:
        """Bar travel (mm) at each force sample, linear between position samples (held at the ends).

        Samples that share one time (the clock alignment holds its times monotonic, so a run of
        records can be given the same one) are paired in order, the last force of such a time with
        the last position of it: a record that carries both keeps its own position, as it does when
        the times rise (``np.interp`` alone would give them all the run's last position)."""
        if self.position_t_s.size == 0:
            return np.full(self.force_t_s.size, np.nan)
        t, x = self.position_t_s, self.position_mm
        if t.size > 1 and np.any(np.diff(t) < 0):  # interp needs rising times (a device clock reset)
            order = np.argsort(t, kind="stable")
            t, x = t[order], x[order]
        ft = self.force_t_s
        out = np.interp(ft, t, x)
        if t.size < 2 or not np.any(np.diff(t) == 0):
            return out
        lo, hi = np.searchsorted(t, ft, "left"), np.searchsorted(t, ft, "right")
        tied = np.flatnonzero(hi - lo > 1)  # forces at a time that several positions share
        if tied.size:
            # how many forces of the same time come after each one (forces are in time order)
            after = np.zeros(tied.size, np.intp)
            if np.all(np.diff(ft) >= 0):
                after = np.searchsorted(ft, ft[tied], "right") - 1 - tied
            idx = np.maximum(hi[tied] - 1 - after, lo[tied])
            out[tied] = x[idx]
        return out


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
        loads: StemLoads | None = None,
        attempt: int = 1,
        friction_fit: bool | None = None,
        before: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> None:
        self.plot_id = plot_id
        self.geometry = geometry
        self.loads = loads or StemLoads()
        self.attempt = attempt
        self.friction_fit = friction_fit
        # (force t s, N, position t s, mm) just before the start: the stand may have begun earlier
        empty = np.empty(0)
        self._before = before if before is not None else (empty, empty, empty, empty)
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
        self._first_move_t: float | None = None  # when the bar first left its start (s)
        self.first_move_k: int | None = None  # its index in the positions find_idle was given
        self.forces_before_move: int | None = None  # force samples of the plot before it (in record order)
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
        t = np.array([t_s])
        self.add_forces(t, np.array([force_n]))
        return self.first_overdue(t) is not None

    def add_forces(self, t_s: np.ndarray, force_n: np.ndarray) -> None:
        """Record forces (host monotonic s, N)."""
        self._force_t.frombytes(np.ascontiguousarray(t_s, float).tobytes())
        self._force.frombytes(np.ascontiguousarray(force_n, float).tobytes())

    def first_overdue(self, t_s: np.ndarray) -> int | None:
        """The first of these sample times at which the plot has been open longer than ``max_plot_s``."""
        limit = self._settings.max_plot_s
        if limit <= 0 or t_s.size == 0:
            return None
        over = np.flatnonzero(t_s * 1e9 - self.start_mono_ns > limit * 1e9)
        return int(over[0]) if over.size else None

    def add_position(self, t_s: float, position_mm: float) -> float | None:
        """Record a position; returns the time (s) of the last motion once the bar has stood still
        for ``idle_end_s`` after moving at least ``min_travel_mm`` in this plot, else None."""
        t, x = np.array([t_s]), np.array([position_mm])
        idle = self.find_idle(t, x)
        self.add_positions(t, x)
        return None if idle is None else idle[1]

    def add_positions(self, t_s: np.ndarray, position_mm: np.ndarray) -> None:
        """Record positions (host monotonic s, mm) without looking for the end (see ``find_idle``)."""
        self._pos_t.frombytes(np.ascontiguousarray(t_s, float).tobytes())
        self._pos.frombytes(np.ascontiguousarray(position_mm, float).tobytes())

    def find_idle(self, t_s: np.ndarray, position_mm: np.ndarray) -> tuple[int, float] | None:
        """Follow the bar through these positions: ``(k, t of the last motion)`` at the first one,
        ``k``, at which it has stood still for ``idle_end_s`` after moving ``min_travel_mm``; None if
        it has not (the motion state then includes them all)."""
        ts, xs = t_s.tolist(), position_mm.tolist()
        if not ts:
            return None
        settings = self._settings
        tol, idle, travel = settings.idle_travel_mm, settings.idle_end_s, settings.min_travel_mm
        first = 0
        if self._anchor is None:
            self._start_x, self._anchor, first = xs[0], (ts[0], xs[0]), 1
        anchor_t, anchor_x = self._anchor
        start_x, moved = self._start_x, self.moved
        found = None
        for k in range(first, len(ts)):  # a dead band: each step depends on the one before
            x = xs[k]
            if abs(x - anchor_x) > tol:
                if self._first_move_t is None:
                    self._first_move_t, self.first_move_k = ts[k], k
                anchor_t, anchor_x = ts[k], x
                if start_x is not None and abs(x - start_x) >= travel:
                    moved = True
            elif idle > 0 and moved and ts[k] - anchor_t >= idle:
                found = (k, anchor_t)
                break
        self._anchor, self.moved = (anchor_t, anchor_x), moved
        return found

    def zero_offset_n(self) -> float | None:
        """The force while the bar stood before its first motion in this plot (`robust_zero` of the
        stand's last ZERO_WINDOW samples, N); None without such a stand (the plot started on the move)."""
        bft, bfv, bpt, bpv = self._before
        pft = np.frombuffer(self._force_t, dtype=float)
        pfv = np.frombuffer(self._force, dtype=float)
        if self.forces_before_move is not None:  # by record order: the same samples at any replay rate
            pft, pfv = pft[: self.forces_before_move], pfv[: self.forces_before_move]
        elif self._first_move_t is not None:
            keep = pft < self._first_move_t
            pft, pfv = pft[keep], pfv[keep]
        if self._start_x is None:
            return None
        away = bpt[np.abs(bpv - self._start_x) > self._settings.idle_travel_mm]  # before the stand
        before = bft > (float(away.max()) if away.size else -np.inf)
        fv = np.concatenate((bfv[before], pfv))[-ZERO_WINDOW:]
        if fv.size < ZERO_MIN_SAMPLES:
            return None
        return robust_zero(fv)

    def finish(
        self, end_mono_ns: int, end_wall_ns: int, reason: str, until_t_s: float | None = None
    ) -> FinishedPlot:
        """The finished plot; samples after ``until_t_s`` (the bar standing still) are left out."""
        zero = self.zero_offset_n()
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
            zero_offset_n=zero,
            loads=self.loads,
            attempt=self.attempt,
            friction_fit=self.friction_fit,
        )
