"""The bar's friction from the recorded trace: the first stem's cycle fitted over a grid of mu.

Why: friction reads like a stiffer stem in the peaks (mu 0.1/0.2/0.3: +8/+15/+22 % on EI), but it
bends the first stem's cycle differently. The friction term grows with the stem's tilt: it adds
nothing while the stem is upright and more and more as it bends, so the cycle's maximum comes later
relative to the slip (mu 0 -> 0.3 on a row of 6 wheat stems: the maximum at 0.69 -> 0.76 of the travel
from contact to slip), and EI only scales the force. So the cycle's shape, normalized in force (EI
free) and in travel (from the contact to the first slip, so the first stem's own length, which the
daemon does not know, scales out), tells mu.

How: per mu of MU_GRID, the reference's first cycle (`hifi_row.run_row`, first stem only, FIT_SEGMENTS
segments, the declared spacing and masses at an EI guess, the front stem at its own length read
from the trace and the stems ahead at the rest of the declared mean) is fitted to the
trace from its start to the first slip the reader found: travel offset (the contact) by a 1-D search,
force scale by linear least squares, the travel scale tied to the slip. The sum of squared residuals
against mu is a parabola near its minimum: its vertex is mu, its curvature with the residual's
variance the standard error. Units: mm, N, N*mm^2.

A bar that also measures its vertical force (a two-axis load cell; the cart of today has one axis)
gives a second channel: the force on the bar is normal to the stem turned by the friction angle,
Fy / Fx = tan(theta - atan mu) at the stem's tilt theta, so Fy tells mu nearly apart from the stem's
length, which moves Fx's shape and the slip the same way as mu (docs/hifi.md, "The bar's vertical
force tells it apart").
Given ``fy_n``, the cycles' Fy is fitted with the same force scale beside Fx, each channel weighted
by its bins' own noise.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar
from stemflex.solver.loads import StemLoads

if TYPE_CHECKING:
    from stemflex.solver.hifi_row.uneven import UnevenRow

Array = NDArray[np.float64]

MU_GRID = (0.0, 0.1, 0.2, 0.3, 0.4)  # the coefficients the cycle is computed at (the fit clips to 0..0.4)
FIT_SEGMENTS = 8  # segments of the cycles' reference runs
FIT_STEP = 0.02  # their largest bar increment, in stem lengths (the cycle is piecewise linear between)
BIN_FRACTION = 1.0 / 400.0  # bin width of travel, in stem lengths (as the whole-trace fit)
MIN_BINS = 30  # bins of the first cycle a fit needs
CONTACT_WINDOW = 0.12  # the contact is searched within this fraction of the cycle before the rise
LENGTH_MU = 0.2  # the friction at which the front stem's length is read from its travel to the slip
LENGTH_BOUND = 0.15  # and its bound, relative to the declared mean length
LENGTH_ITER = 5  # cycles the front length's secant may take
LENGTH_STEP = 0.005  # and its resolution (a 0.5 % length moves the fitted mu by about 0.005)
_KEY_DIGITS = 3  # significant digits of w, q in the cycles' cache key
_MAX_KEPT = 512  # cycles kept per process (one reference run each)
REST_DIGITS = 3  # digits of the stems-ahead length ratio in the cycles' key
REST_TIP_MARGIN = 0.97  # the stems ahead are modelled at the mean length only below their tips
_KEPT: dict[tuple[float, float, int, float, float, float, float], Cycle] = {}


@dataclass(frozen=True)
class DeclaredRow:
    """The plot's row as declared: the stems' mean length, the bar's height and the stems' mean
    spacing (mm), and the stem count. The fit's cycles are the first stem's of an evenly spaced row
    of them (the front stem's own length read from the trace where asked, the stems ahead at the
    rest of the mean)."""

    length_mm: float
    height_mm: float
    spacing_mm: float
    stems: int


@dataclass(frozen=True)
class Cycle:
    """The first stem's cycle, dimensionless: Fx l^2 / EI (f) and the stems' vertical force on the
    bar Fy l^2 / EI (g, + up) against y = travel / l from the contact, up to the slip at y_slip."""

    y: Array
    f: Array
    y_slip: float
    g: Array


@dataclass(frozen=True)
class _Bins:
    """The trace binned in travel (mm) up to the first slip: Fx (N) and, where measured, Fy (N) with
    its weight against Fx (the ratio of the channels' noise variances)."""

    x: Array
    f: Array
    g: Array | None = None
    g_weight: float = 1.0

    @functools.cached_property
    def data(self) -> Array:
        """What the cycle's model is fitted to: Fx, then Fy scaled by the square root of its weight."""
        return self.f if self.g is None else np.concatenate([self.f, math.sqrt(self.g_weight) * self.g])


@dataclass(frozen=True)
class FrictionFit:
    """mu fitted to one trace's first cycle, its standard error, and the fit's figures per grid mu.
    ``error`` is "" when fitted; ``edge``: the minimum at the grid's end (mu outside 0..0.4)."""

    mu: float
    mu_se: float
    sse: tuple[float, ...]
    grid: tuple[float, ...]
    bins: int
    edge: bool
    error: str = ""
    front_length_mm: float = float("nan")  # the front stem's length the cycles were computed for
    rms_n: float = float("nan")  # the best fit's residual (rms over the bins), N
    noise_n: float = float("nan")  # the bins' own noise (from their second differences), N


def _sig(v: float) -> float:
    return float(f"{v:.{_KEY_DIGITS}g}") if v else 0.0


def _row_ahead(h: float, s: float, t: int, rest: float) -> UnevenRow | None:
    """The row the front stem pushes: stem 0 of length 1 (the front stem's own, read from the trace),
    the t - 1 stems ahead at ``rest`` (their length over the front stem's), evenly spaced;
    None where that is the even row (rest 1, or stems ahead too short for the bar's height)."""
    if t < 2 or rest == 1.0 or not h < REST_TIP_MARGIN * rest:
        return None
    from stemflex.solver.hifi_row import UnevenRow

    lengths = np.full(t, rest)
    lengths[0] = 1.0
    return UnevenRow(np.arange(t, dtype=float) * s, lengths, np.ones(t))


def _cycle(h: float, s: float, t: int, w: float, q: float, mu: float, rest: float = 1.0) -> Cycle:
    from stemflex.solver.hifi_row import run_row

    row = _row_ahead(h, s, t, rest)
    # the stems ahead carry the same masses: a head of the same weight, the same own mass spread over
    # their length (per length q / rest in the front stem's units)
    q_per: float | Array = q if row is None else np.array([q] + [q / rest] * (t - 1))
    tr = run_row(h, s, t, segments=FIT_SEGMENTS, max_step=FIT_STEP, first_only=True, row=row,
                 head=w, stem_weight=q_per, bar_friction=mu)  # fmt: skip
    y = np.asarray(tr.xb, dtype=float)
    f = np.asarray(tr.fx, dtype=float)
    g = np.asarray(tr.fy, dtype=float)
    y_slip = float(tr.slip_xb[0])
    keep = y <= y_slip
    return Cycle(y[keep], f[keep], y_slip, g[keep])


def first_cycle(h: float, s: float, t: int, w: float, q: float, mu: float, rest: float = 1.0) -> Cycle:
    """The reference's first cycle at h/l, s/l, t stems, head w = W l^2/EI, own weight q = q l^3/EI
    and bar friction mu, l the front stem's length and the stems ahead ``rest`` times as long (kept
    per process; w, q rounded to 3 significant digits). Within a `loads_exact.time_bound` that has
    passed, a cycle not kept raises CorrectionPending."""
    key = (round(h, 9), round(s, 9), int(t), _sig(w), _sig(q), round(mu, 6), round(rest, REST_DIGITS))
    if key not in _KEPT:
        from stemflex.solver.loads_exact import check_time_bound

        check_time_bound(f"the friction fit at h/l {h:.4g}, s/l {s:.4g}, {t} stems")
        if len(_KEPT) >= _MAX_KEPT:
            _KEPT.pop(next(iter(_KEPT)))  # the oldest
        _KEPT[key] = _cycle(*key)
    return _KEPT[key]


def _bins(x: Array, width: float, *channels: Array) -> tuple[Array, list[Array]]:
    """The travel's bins of ``width`` (their mean x) and each channel's mean in them."""
    idx = np.floor((x - x.min()) / width).astype(np.int64)
    cnt = np.bincount(idx)
    has = cnt > 0
    return (np.bincount(idx, weights=x)[has] / cnt[has],
            [np.bincount(idx, weights=c)[has] / cnt[has] for c in channels])  # fmt: skip


def _sse(cycle: Cycle, b: _Bins, x_slip: float, x0: float) -> tuple[float, float]:
    """(force scale, SSE) of the cycle with its contact at x0 and its slip at x_slip; with Fy, both
    channels share the scale (EI) and Fy's squares count g_weight times."""
    span = x_slip - x0
    if not span > 0:
        return 0.0, math.inf
    y = (b.x - x0) / span * cycle.y_slip
    m = np.interp(y, cycle.y, cycle.f, left=0.0, right=float(cycle.f[-1]))
    if b.g is not None:
        n = np.interp(y, cycle.y, cycle.g, left=0.0, right=float(cycle.g[-1]))
        m = np.concatenate([m, math.sqrt(b.g_weight) * n])
    mm = float(m @ m)
    if mm <= 0:
        return 0.0, math.inf
    a = float(m @ b.data) / mm
    return a, float(np.sum((b.data - a * m) ** 2))


def _fit_one(cycle: Cycle, b: _Bins, x_slip: float, x_rise: float) -> tuple[float, float]:
    """(SSE, contact x) at the best contact, searched around the trace's rise."""
    span = x_slip - x_rise
    lo, hi = x_rise - CONTACT_WINDOW * span, x_rise + 0.5 * CONTACT_WINDOW * span
    grid = np.linspace(lo, hi, 41)
    sse = np.array([_sse(cycle, b, x_slip, g)[1] for g in grid])
    i = int(np.argmin(sse))
    a, c = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    res = minimize_scalar(lambda g: _sse(cycle, b, x_slip, g)[1], bounds=(a, c), method="bounded",
                          options={"xatol": 1e-5 * span})  # fmt: skip
    if res.fun <= sse[i]:
        return float(res.fun), float(res.x)
    return float(sse[i]), float(grid[i])


def _vertex(grid: Array, sse: Array, sigma2: float) -> tuple[float, float, bool]:
    """(mu, standard error, at the edge) from the parabola through the grid's three points around
    the minimum."""
    i = int(np.argmin(sse))
    edge = i in (0, grid.size - 1)
    j = int(np.clip(i, 1, grid.size - 2))
    g, s = grid[j - 1 : j + 2], sse[j - 1 : j + 2]
    c2, c1, _ = np.polyfit(g, s, 2)
    if not c2 > 0:
        return float(grid[i]), math.inf, True
    mu = float(np.clip(-c1 / (2.0 * c2), grid[0], grid[-1]))
    return mu, math.sqrt(sigma2 / c2), edge and abs(mu - grid[i]) < 1e-12


def _binned(x_mm: ArrayLike, fx_n: ArrayLike, fy_n: ArrayLike | None, slip_x_mm: float,
            width_mm: float) -> _Bins | str:  # fmt: skip
    """The trace's bins of ``width_mm`` up to the first slip (the last one left out: the reader's
    slip may sit a sample off), or why there are too few. A sample counts where every channel given
    is finite; Fy's weight is the ratio of the channels' noise variances."""
    x = np.asarray(x_mm, dtype=float)
    f = np.asarray(fx_n, dtype=float)
    fy = None if fy_n is None else np.asarray(fy_n, dtype=float)
    if fy is not None and fy.shape != f.shape:
        return f"fy_n needs one value per sample of fx_n ({fy.shape} against {f.shape})"
    ok = np.isfinite(x) & np.isfinite(f) & (x <= slip_x_mm)
    if fy is not None:
        ok &= np.isfinite(fy)
    if not (math.isfinite(slip_x_mm) and ok.sum() >= MIN_BINS):
        return "too few samples before the first slip"
    xb, means = _bins(x[ok], width_mm, f[ok], *(() if fy is None else (fy[ok],)))
    xb, fb, gb = xb[:-1], means[0][:-1], (means[1][:-1] if fy is not None else None)
    if xb.size < MIN_BINS:
        return f"{xb.size} bins of travel before the first slip (at least {MIN_BINS})"
    weight = 1.0
    if gb is not None:
        nf, ng = _bin_noise(fb), _bin_noise(gb)
        weight = (nf / ng) ** 2 if nf > 0 and ng > 0 else 1.0
    return _Bins(xb, fb, gb, weight)


def fit_friction(
    x_mm: ArrayLike,
    fx_n: ArrayLike,
    row: DeclaredRow,
    *,
    slip_x_mm: float,
    ei_guess_n_mm2: float,
    loads: StemLoads | None = None,
    grid: tuple[float, ...] = MU_GRID,
    fit_length: bool = True,
    ahead_at_mean: bool = True,
    fy_n: ArrayLike | None = None,
) -> FrictionFit:
    """mu of the bar on the stems from the trace (x: travel, mm; Fx: N) up to its first slip
    (``slip_x_mm``, the reader's), for the declared ``row`` carrying
    ``loads``' masses (its bar_friction is ignored) at about ``ei_guess_n_mm2`` (the masses' weight
    relative to EI). fit_length: the front stem's own length from its travel to the slip (else the
    declared mean). The stems ahead: at the rest of the declared mean
    (t l - l_front) / (t - 1); ahead_at_mean=False: at the front stem's length (an even row).
    fy_n: the stems' vertical force on the bar (N, + up) at the same samples, where the bar measures
    it, fitted beside Fx. A best fit whose residual is far above the bins' noise is an error (not
    the first stem's slip or not the declared row). Never raises for bad data: the result carries an
    error text."""
    nan = float("nan")
    g = np.asarray(grid, dtype=float)

    def failed(why: str, bins: int = 0) -> FrictionFit:
        return FrictionFit(nan, nan, (), tuple(g), bins, False, why)

    length_mm = row.length_mm
    if not (ei_guess_n_mm2 > 0 and math.isfinite(ei_guess_n_mm2)):
        return failed(f"the EI guess must be finite and > 0, got {ei_guess_n_mm2!r}")
    b = _binned(x_mm, fx_n, fy_n, slip_x_mm, BIN_FRACTION * length_mm)
    if isinstance(b, str):
        return failed(b)
    xb, fb = b.x, b.f
    top = float(np.max(fb))
    if not top > 0:
        return failed("no force before the first slip", xb.size)
    # the rise: the last bin below 10 % of the top before the top (the first bin above it would be a
    # noise spike in the stretch before the contact as often as the rise)
    below = np.nonzero(fb[: int(np.argmax(fb))] < 0.1 * top)[0]
    x_rise_trace = float(xb[below[-1] + 1]) if below.size else float(xb[0])
    bare = StemLoads() if loads is None else StemLoads(loads.head_mass_g, loads.stem_mass_g)

    def cycle_at(length: float, mu: float) -> Cycle:
        w, q, _ = bare.dimensionless(ei_guess_n_mm2, length)
        # the stems ahead: the declared mean is over all t stems, the front one's read apart
        t = row.stems
        ahead = (t * row.length_mm - length) / (t - 1) if t > 1 else length
        rest = round(max(ahead, 0.5 * row.length_mm) / length, REST_DIGITS) if ahead_at_mean else 1.0
        return first_cycle(row.height_mm / length, row.spacing_mm / length, t, w, q, mu, rest)

    def fit_at(cyc: Cycle) -> tuple[float, float]:
        rise = np.nonzero(cyc.f >= 0.1 * float(np.max(cyc.f)))[0]
        y_rise = float(cyc.y[rise[0]]) if rise.size else 0.0
        # the trace's rise (10 % of its top) less the cycle's own travel to 10 %, stretched to the slip
        frac = y_rise / cyc.y_slip
        x_rise = (x_rise_trace - frac * slip_x_mm) / (1.0 - frac) if frac < 1 else float(xb[0])
        return _fit_one(cyc, b, slip_x_mm, x_rise)

    length = _front_length(cycle_at, fit_at, length_mm, slip_x_mm) if fit_length else length_mm
    if abs(length / length_mm - 1.0) >= LENGTH_BOUND - 1e-9:
        # a travel to the slip no front stem within the bound makes: the reader's first slip is not
        # the first stem's (a slip hidden in a dense row), or the geometry is not the row's
        why = (f"the travel from contact to the first slip found would need a front stem "
               f"{length / length_mm:.2f} x the declared length: not the first stem's slip")  # fmt: skip
        return failed(why, xb.size)
    sse = np.array([fit_at(cycle_at(length, float(mu)))[0] for mu in g])
    sigma2 = float(np.min(sse)) / max(b.data.size - 3, 1)
    rms, noise = math.sqrt(float(np.min(sse)) / b.data.size), _bin_noise(fb)
    if rms > MISFIT_FACTOR * max(noise, MISFIT_FLOOR * top):
        # the cycle explains the trace no better than this: the reader's first slip is not the
        # first stem's, or the row is not one the declared geometry makes
        why = (f"the first cycle does not fit the trace (residual {rms:.3g} N, noise {noise:.3g} N): "
               f"not the first stem's slip, or not the declared row")  # fmt: skip
        return FrictionFit(nan, nan, tuple(float(v) for v in sse), tuple(float(v) for v in g), int(xb.size),
                           False, why, length, rms, noise)  # fmt: skip
    mu, se, edge = _vertex(g, sse, sigma2)
    return FrictionFit(mu, se, tuple(float(v) for v in sse), tuple(float(v) for v in g), int(xb.size), edge,
                       front_length_mm=length, rms_n=rms, noise_n=noise)  # fmt: skip


def _bin_noise(fb: Array) -> float:
    """The noise of the binned force (N): its second differences' median absolute value (a smooth
    cycle's are far smaller on bins of l/400), scaled to a gaussian's sd (var of a second difference
    of white noise: 6 sigma^2)."""
    if fb.size < 3:
        return math.nan
    return float(np.median(np.abs(np.diff(fb, 2)))) / 0.6745 / math.sqrt(6.0)


def _front_length(
    cycle_at: Callable[[float, float], Cycle], fit_at: Callable[[Cycle], tuple[float, float]],
    length_mm: float, slip_x_mm: float,
) -> float:  # fmt: skip
    """The front stem's own length (mm) from its travel from contact to slip: the root of
    g(l) = (slip - contact(l)) - l y_slip(l), the contact fitted with the cycle of a front stem of
    length l (and the stems ahead at the rest of the declared mean), at LENGTH_MU; secant steps from
    the declared length and 5 % off it until a step is below LENGTH_STEP (at most LENGTH_ITER cycles;
    the contact a wrong cycle fits is far off, so one step from the declared length is not enough:
    docs/hifi.md). Bounded to +-LENGTH_BOUND, rounded to LENGTH_STEP (plots share the runs)."""
    step = LENGTH_STEP * length_mm
    lo, hi = (1 - LENGTH_BOUND) * length_mm, (1 + LENGTH_BOUND) * length_mm

    def snap(v: float) -> float:
        return round(float(np.clip(v, lo, hi)) / step) * step

    def g(v: float) -> float:
        cyc = cycle_at(v, LENGTH_MU)
        return slip_x_mm - fit_at(cyc)[1] - v * cyc.y_slip

    xs = [snap(length_mm)]
    gs = [g(xs[0])]
    xs.append(snap(length_mm * (1.05 if gs[0] > 0 else 0.95)))
    gs.append(g(xs[1]))
    while len(xs) < LENGTH_ITER and gs[-1] != gs[-2]:
        nxt = snap(xs[-1] - gs[-1] * (xs[-1] - xs[-2]) / (gs[-1] - gs[-2]))
        if nxt in xs:  # converged to the resolution
            break
        xs.append(nxt)
        gs.append(g(nxt))
    return xs[int(np.argmin(np.abs(gs)))]


# the fit's standard error above which mu counts as not told apart from EI (docs/hifi.md, "Friction
# from the trace": the study's spread of fitted mu on uneven wheat rows)
UNRESOLVED_SE = 0.05
# a fit whose residual exceeds MISFIT_FACTOR x max(the bins' noise, MISFIT_FLOOR x the cycle's top) is
# not taken (docs/hifi.md, "Friction from the trace": residuals of fits measured on uneven rows)
MISFIT_FACTOR, MISFIT_FLOOR = 3.0, 0.02
MU_ROUND = 0.01  # the fitted mu is solved at this resolution (its error is several times larger)


@dataclass(frozen=True)
class FrictionEstimate:
    """EI (N*mm^2) and the bar's friction of one plot: ``mu`` the coefficient EI was solved with (the
    fitted one where ``resolved``, else the fallback), ``fit`` what the trace gave."""

    ei_n_mm2: float
    mu: float
    resolved: bool
    fit: FrictionFit
    why: str  # "" when resolved, else why the fallback was used


def estimate(
    x_mm: ArrayLike,
    fx_n: ArrayLike,
    row: DeclaredRow,
    *,
    slip_x_mm: float,
    loads: StemLoads,
    ei_at: Callable[[float], float],
    se_max: float = UNRESOLVED_SE,
    fy_n: ArrayLike | None = None,
) -> FrictionEstimate:
    """(EI, mu) of one plot of the declared ``row``: EI at the declared (fallback) friction,
    ``bar_friction`` of ``loads``, first (``ei_at(mu)``: EI from the plot's peaks in exact mode with
    the plot's masses and friction mu, e.g. `loads_exact` through `exact_table.solve`), mu fitted to
    the first cycle at that EI, then EI at the fitted mu (rounded to MU_ROUND) where the fit resolves
    it (standard error <= se_max, the minimum inside the grid), else the fallback's EI. fy_n: the
    bar's vertical force at the same samples, where measured (`fit_friction`)."""
    fallback = loads.bar_friction
    ei0 = ei_at(fallback)
    if not (math.isfinite(ei0) and ei0 > 0):
        nan = float("nan")
        fit = FrictionFit(nan, nan, (), MU_GRID, 0, False, "no EI at the declared friction")
        return FrictionEstimate(ei0, fallback, False, fit, fit.error)
    fit = fit_friction(x_mm, fx_n, row, slip_x_mm=slip_x_mm, ei_guess_n_mm2=ei0, loads=loads, fy_n=fy_n)
    if fit.error:
        why = fit.error
    elif fit.edge:
        why = f"the fit's minimum is at the grid's end (mu {fit.mu:g})"
    elif not fit.mu_se <= se_max:
        why = f"standard error {fit.mu_se:.3g} above {se_max:g}"
    else:
        mu = round(fit.mu / MU_ROUND) * MU_ROUND
        ei = ei_at(mu)
        if math.isfinite(ei) and ei > 0:
            return FrictionEstimate(ei, mu, True, fit, "")
        why = f"no EI at the fitted friction {mu:g}"
    return FrictionEstimate(ei0, fallback, False, fit, why)
