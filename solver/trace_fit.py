"""Whole-trace estimator: EI and the travel offset fitted to every sample of a plot's force trace.

Why: for a fixed geometry Fx(x) = EI / l^2 * f((x - x0) / l; h/l, s/l, t), so the whole trace, not
only m peaks, fixes EI (a linear least-squares scale) and the offset x0 (the travel at which the bar
reaches the first stem; a 1-D search). The unit curve f comes from the closed form (`curve.force_curve`,
"prbm") or from the reference's first cycles shipped in the exact table ("hifi"): cycle k of a row
of t stems is the first cycle of a row of t - k + 1 stems shifted by (k - 1) s (`table_build`), shown
from the slip of stem k - 1 to its own slip.

Robustness: samples are averaged into bins of travel (a stop or a slow stretch of the bar, many
samples at one x, weighs as much as a stretch passed quickly: the fit is Fx against x, not time),
and the fit is a Huber-weighted least squares (iteratively reweighted), so a stem that snaps early
or a glitch moves the result little. Units: mm, N, N*mm^2.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar
from stemflex.solver.flags import Flag
from stemflex.solver.loads import NEAR_BUCKLING_FRACTION, StemLoads, buckling_fraction
from stemflex.solver.pchip import PchipInterpolator

Array = NDArray[np.float64]

MODELS = ("prbm", "hifi")
# a trace whose rms residual exceeds this fraction of the largest fitted force is flagged
# trace_unexplained: the reference's own traces with noise of 5 % of the peak fit to below 0.05
# (measured, docs/hifi.md), while the closed form's curve leaves 0.1-0.4 of the peak on reference
# traces of deep bars, where its EI is off by tens of percent
UNEXPLAINED_FRACTION = 0.08
BIN_FRACTION = 1.0 / 400.0  # bin width of travel, in stem lengths (0.45 mm at l = 180 mm)
MIN_BINS = 20
HUBER_C = 2.0  # residuals beyond HUBER_C robust sigmas get weight HUBER_C sigma / |r|
HUBER_ROUNDS = 3
OFFSET_WINDOW = 0.15  # the offset is searched within +-0.15 l of the estimate from the trace's rise
SPACING_WINDOW = 0.25  # fit_spacing: within +-25 % of the given spacing
MAX_ROW = 200  # stems a curve is built for (an unknown row length is estimated from the trace)


@dataclass(frozen=True)
class TraceFit:
    """The fit of one trace. NaN values and a non-empty `error` when it could not be made."""

    ei_n_mm2: float
    offset_mm: float  # travel (the trace's x) at which the bar reaches the first stem
    spacing_mm: float  # fitted (fit_spacing) or given
    residual_rms_n: float
    residual_fraction: float  # residual_rms_n / largest fitted Fx
    samples_used: int
    stems_used: int
    flags: int  # solver.flags.Flag bitmask
    error: str  # "" when solved
    model: str


@dataclass(frozen=True)
class UnitCurve:
    """f(y): Fx l^2 / EI against y = (x - x0) / l, piecewise linear (0 outside)."""

    y: Array
    f: Array
    rise_y: float  # where the first cycle first reaches 10 % of its largest value
    slips: Array  # (t,) y at which each stem goes under the bar
    flags: int


def _failed(error: str, model: str, spacing_mm: float, flags: int = 0, samples: int = 0) -> TraceFit:
    nan = float("nan")
    return TraceFit(nan, nan, float(spacing_mm), nan, nan, samples, 0, int(flags), error, model)


def _rise(y: Array, f: Array) -> float:
    top = float(np.max(f[: max(2, f.size // 4)])) if f.size else 0.0
    above = np.nonzero(f >= 0.1 * max(top, 1e-300))[0]
    return float(y[above[0]]) if above.size else 0.0


def prbm_unit_curve(length_mm: float, height_mm: float, spacing_mm: float, stems: int) -> UnitCurve:
    """The closed form's curve (`force_curve`) in units of EI / l^2 and l."""
    from stemflex.solver.curve import force_curve

    ei = length_mm**2  # then Fx in N is Fx l^2 / EI
    c = force_curve(length_mm, height_mm, spacing_mm, stems, ei, n_points_per_stem=120)
    y = c.x_mm / length_mm
    first = y <= c.peak_x_mm[0] / length_mm + 1e-12
    return UnitCurve(y, c.fx_n, _rise(y[first], c.fx_n[first]), c.peak_x_mm / length_mm, int(c.flags))


@functools.lru_cache(maxsize=64)
def _first_cycles(
    h: float, s: float, pchip: type[PchipInterpolator] = PchipInterpolator
) -> tuple[Array, Array, Array, NDArray[np.int64]] | None:
    """Per n = 1..max_stems at (h/l, s/l): the first cycle's peak, end travel and normalized shape
    (interpolated between the table's nodes like the peaks), and the slice index per n; None outside.
    `pchip`: the project's PCHIP (scipy's arithmetic, without scipy.interpolate's import); any class
    with scipy's PchipInterpolator(x, y, axis)(points) call."""
    from stemflex.solver.exact_table import shipped_table

    tab = shipped_table()
    T = tab.max_stems
    ns = np.arange(1, T + 1)
    k, reason = tab.stems_slice(np.full(T, h), np.full(T, s), ns)
    if np.any((reason == 1) | (reason == 5)):
        return None
    peaks = tab.peaks_hat(np.full(T, h), np.full(T, s), ns)[0]
    log_s = np.log(tab.spacing_ratios)
    ls = np.log(min(s, float(tab.spacing_ratios[-1])))
    nh, n_s, _, m = tab.trace_shape.shape
    rel_end = tab.relative_log(tab.end_y, 2)  # the slip travel relative to the lone stem's
    vals = np.concatenate([tab.trace_shape.reshape(nh, n_s, T * m).astype(float), rel_end], axis=2)
    ih = np.clip(np.searchsorted(tab.height_ratios, h), 1, nh - 1)
    lo = max(ih - 2, 0)
    hi = min(ih + 2, nh)  # PCHIP is local: 4 rows around the point give the same value
    hs = tab.height_ratios[lo:hi]
    cols = pchip(log_s, vals[lo:hi], axis=1)(ls)
    out = pchip(hs, cols, axis=0)(h) if hs.size > 1 else cols[0]
    shape = out[: T * m].reshape(T, m)
    end = np.exp(out[T * m :] + tab.lone_log(np.array([h]))[2, 0])
    return peaks, end, shape, k


def hifi_unit_curve(
    height_ratio: float, spacing_ratio: float, stems: int, bar_radius_ratio: float = 0.0
) -> UnitCurve | str:
    """The reference's whole-row curve from the exact table's first cycles, or why it is not covered.

    A round bar: the point bar's curve at the contact height (`contact_height`: exact at the first
    peak to first order in R; the rest of the cycle keeps the peak's contact angle, and the travel
    offset to the bar's centre is fitted)."""
    from stemflex.solver.contact_height import MAX_RADIUS_RATIO, contact_height_ratios
    from stemflex.solver.exact_table import shipped_table

    tab = shipped_table()
    if bar_radius_ratio > 0:
        if bar_radius_ratio > MAX_RADIUS_RATIO:
            r = f"{bar_radius_ratio:.4g}"
            return f"outside the hifi table: bar radius / l = {r} (checked 0..{MAX_RADIUS_RATIO:g})"
        hc = contact_height_ratios(tab, np.array([height_ratio]), np.array([spacing_ratio]),
                                   np.array([int(stems)]), np.array([bar_radius_ratio]))  # fmt: skip
        if not np.isfinite(hc[0]):
            return (f"outside the hifi table: bar radius / l = {bar_radius_ratio:.4g} puts the contact "
                    f"below the table's h/l = {tab.height_ratios[0]:g}")  # fmt: skip
        height_ratio = float(hc[0])
    got = _first_cycles(float(height_ratio), float(spacing_ratio))
    if got is None:
        return f"outside the hifi table: h/l = {height_ratio:.4g}, s/l = {spacing_ratio:.4g}"
    peaks, end, shape, _ = got
    T = tab.max_stems
    t = int(stems)
    sat = tab.stems_slice(np.array([height_ratio]), np.array([spacing_ratio]), np.array([0]))[1][0] == 0
    if t > T and not sat:
        return (f"outside the hifi table: {t} stems, and the chain at h/l = {height_ratio:.4g}, "
                f"s/l = {spacing_ratio:.4g} still grows at the table's {T} stems")  # fmt: skip
    if np.any(~np.isfinite(peaks[: min(t, T)])):
        where = f"h/l = {height_ratio:.4g}, s/l = {spacing_ratio:.4g}"
        return f"outside the hifi table: no reference result near {where}"
    m = shape.shape[1]
    u = np.linspace(0.0, 1.0, m)
    sig = float(spacing_ratio)
    ys: list[Array] = []
    fs: list[Array] = []
    for kk in range(1, t + 1):
        n = min(t - kk + 1, T)  # stems from the front one to the row's end (saturated beyond T)
        e, g = end[n - 1], peaks[n - 1] * shape[n - 1]
        yl = e * u
        shift = (kk - 1) * sig
        if kk == 1:
            ys.append(yl)
            fs.append(g)
            continue
        n_prev = min(t - kk + 2, T)
        lo = end[n_prev - 1] - sig  # the previous stem slips here (local travel of this cycle)
        keep = yl > lo
        if lo >= 0:
            y0, f0 = np.array([lo]), np.interp([lo], yl, g)
        else:
            y0, f0 = np.array([lo, 0.0]), np.zeros(2)
            keep &= yl > 0
        ys.append(np.concatenate([y0, yl[keep]]) + shift + 1e-9)
        fs.append(np.concatenate([f0, g[keep]]))
    y_end = (t - 1) * sig + end[0]
    ys.append(np.array([y_end + 2e-9]))
    fs.append(np.zeros(1))
    y = np.concatenate(ys)
    f = np.concatenate(fs)
    slips = np.array([(kk - 1) * sig + end[min(t - kk + 1, T) - 1] for kk in range(1, t + 1)])
    return UnitCurve(y, f, _rise(y[:m], f[:m]), slips, 0)


def cycle_maxima(curve: UnitCurve) -> Array:
    """Per stem, the curve's largest force over that stem's own cycle (from the slip before it to its
    own), in the curve's units: what a reader of the stems' maxima sees. Not the first-cycle peak of
    the row from that stem on where the force falls before the slip (a dense row, a long travel):
    then a cycle's largest force is at its start, the previous stem's slip."""
    edges = np.concatenate([[-np.inf], curve.slips])
    out = np.full(curve.slips.size, np.nan)
    for k in range(curve.slips.size):
        inside = (curve.y > edges[k] + 1e-7) & (curve.y <= edges[k + 1] + 1e-7)
        if np.any(inside):
            out[k] = float(np.max(curve.f[inside]))
    return out


def _bins(x: Array, fx: Array, width: float) -> tuple[Array, Array, int]:
    """Mean x and Fx per bin of travel (empty bins dropped) and the number of samples used."""
    ok = np.isfinite(x) & np.isfinite(fx)
    x, fx = x[ok], fx[ok]
    if x.size == 0:
        return x, fx, 0
    idx = np.floor((x - x.min()) / width).astype(np.int64)
    cnt = np.bincount(idx)
    has = cnt > 0
    xs = np.bincount(idx, weights=x)[has] / cnt[has]
    fs = np.bincount(idx, weights=fx)[has] / cnt[has]
    return xs, fs, int(x.size)


def _estimate_stems(xb: Array, fb: Array, spacing_mm: float, lone_span_mm: float) -> int:
    """Stems in a row of unknown length from the span of the trace that carries force: (t - 1) s plus
    a lone stem's travel from its rise to its slip (the last stem is alone)."""
    big = np.nonzero(fb > 0.1 * np.max(fb))[0]
    if big.size == 0:
        return 1
    span = xb[big[-1]] - xb[big[0]]
    return int(np.clip(round((span - lone_span_mm) / spacing_mm) + 1, 1, MAX_ROW))


class _Objective:
    """Weighted least squares of the bins against EI / l^2 * f((x - x0) / l) for a given x0."""

    def __init__(self, curve: UnitCurve, xb: Array, fb: Array, length_mm: float) -> None:
        self.curve, self.xb, self.fb, self.l = curve, xb, fb, length_mm
        self.w = np.ones(xb.size)

    def model(self, x0: float) -> Array:
        return np.interp((self.xb - x0) / self.l, self.curve.y, self.curve.f, left=0.0, right=0.0)

    def scale(self, x0: float) -> tuple[float, float]:
        """(EI / l^2, weighted sum of squared residuals) at offset x0."""
        m = self.model(x0)
        wm = self.w * m
        mm = float(wm @ m)
        if mm <= 0:
            return 0.0, float(self.w @ self.fb**2)
        a = float(wm @ self.fb) / mm
        return a, float(self.w @ (self.fb - a * m) ** 2)

    def best_offset(self, centre: float, half: float) -> float:
        grid = centre + np.linspace(-half, half, 61)
        sse = np.array([self.scale(g)[1] for g in grid])
        i = int(np.argmin(sse))
        step = grid[1] - grid[0]
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
        if hi - lo < step:
            return float(grid[i])
        res = minimize_scalar(lambda g: self.scale(g)[1], bounds=(lo, hi), method="bounded",
                              options={"xatol": 1e-6 * self.l})  # fmt: skip
        return float(res.x) if res.fun <= sse[i] else float(grid[i])


def _fit_offset(curve: UnitCurve, xb: Array, fb: Array, length_mm: float) -> tuple[float, float, _Objective]:
    """(EI / l^2, offset) by Huber-weighted least squares; the offset first from the trace's rise."""
    obj = _Objective(curve, xb, fb, length_mm)
    above = np.nonzero(fb >= 0.1 * np.max(fb))[0]
    x_rise = xb[above[0]] if above.size else xb[0]
    x0 = obj.best_offset(x_rise - curve.rise_y * length_mm, OFFSET_WINDOW * length_mm)
    for _ in range(HUBER_ROUNDS):
        a, _ = obj.scale(x0)
        r = fb - a * obj.model(x0)
        sigma = 1.4826 * float(np.median(np.abs(r - np.median(r))))
        if not sigma > 0:
            break
        obj.w = np.minimum(1.0, HUBER_C * sigma / np.maximum(np.abs(r), 1e-300))
        x0 = obj.best_offset(x0, 0.02 * length_mm)
    a, _ = obj.scale(x0)
    return a, x0, obj


def _curve(model: str, length_mm: float, height_mm: float, spacing_mm: float, stems: int,
           bar_radius_mm: float) -> UnitCurve | str:  # fmt: skip
    if model == "prbm":
        try:
            return prbm_unit_curve(length_mm, height_mm, spacing_mm, stems)
        except ValueError as exc:
            return str(exc)
    return hifi_unit_curve(height_mm / length_mm, spacing_mm / length_mm, stems, bar_radius_mm / length_mm)


def fit_trace(
    x_mm: ArrayLike,
    fx_n: ArrayLike,
    *,
    length_mm: float,
    height_mm: float,
    spacing_mm: float,
    stems: int | None,
    model: str = "prbm",
    fit_spacing: bool = False,
    bar_radius_mm: float = 0.0,
    max_stems: int | None = None,
    loads: StemLoads | None = None,
) -> TraceFit:
    """Fit EI (N*mm^2) and the offset (mm) of one plot's trace Fx(x) (x: the bar's travel, mm; Fx: N).

    stems: stems in the row (None: estimated from the span of the trace that carries force);
    max_stems: fit only the first that many stem cycles (the rest of the trace is left out);
    fit_spacing: fit the spacing too (within +-25 % of spacing_mm); bar_radius_mm: a round bar
    (exact mode: the point bar at the contact height, `contact_height`; the closed form is a point-bar model
    and flags `bar_radius_ignored`). loads (heads, stem masses, friction): the unit curves are the
    weightless, frictionless stem's, so a fit given loads is flagged `loads_not_modelled` (and
    `near_buckling`): with loads, the peaks estimator in exact mode honours them. Never raises for bad
    data: the result carries an error text.
    """
    if model not in MODELS:
        return _failed(f"model must be one of {', '.join(MODELS)}, got {model!r}", str(model), spacing_mm)
    geo = {
        "length_mm": length_mm,
        "height_mm": height_mm,
        "spacing_mm": spacing_mm,
        "bar_radius_mm": bar_radius_mm,
    }
    for name, v in geo.items():
        if not (
            isinstance(v, int | float | np.floating | np.integer)
            and np.isfinite(v)
            and (v > 0 or (name == "bar_radius_mm" and v == 0))
        ):
            return _failed(f"{name} must be a positive finite number ({name}={v!r})", model, spacing_mm)
    if not height_mm < length_mm:
        why = f"height_mm must be below length_mm (height_mm={height_mm:g}, length_mm={length_mm:g})"
        return _failed(why, model, spacing_mm)
    for name, count in (("beams", stems), ("max_stems", max_stems)):
        if count is not None and not (isinstance(count, int | np.integer) and 1 <= count <= MAX_ROW):
            why = f"{name} must be a whole number 1..{MAX_ROW} or None ({name}={count!r})"
            return _failed(why, model, spacing_mm)
    try:
        x = np.asarray(x_mm, dtype=float).ravel()
        fx = np.asarray(fx_n, dtype=float).ravel()
    except (TypeError, ValueError):
        return _failed("x_mm and fx_n must be arrays of numbers", model, spacing_mm)
    if x.shape != fx.shape:
        return _failed(f"x_mm and fx_n differ in length ({x.size} and {fx.size})", model, spacing_mm)
    flags = int(Flag.BAR_RADIUS_IGNORED) if (model == "prbm" and bar_radius_mm > 0) else 0
    if loads is not None and not loads.none:
        flags |= int(Flag.LOADS_NOT_MODELLED)
    xb, fb, used = _bins(x, fx, BIN_FRACTION * length_mm)
    if xb.size < MIN_BINS or not np.max(fb) > 0:
        return _failed(f"too short a trace: {xb.size} bins of travel with force (at least {MIN_BINS})",
                       model, spacing_mm, flags, used)  # fmt: skip

    def attempt(s_mm: float) -> tuple[float, float, _Objective, UnitCurve, int] | str:
        if stems is not None:
            candidates = [int(stems)]
        else:
            probe = _curve(model, length_mm, height_mm, s_mm, 1, bar_radius_mm)
            if isinstance(probe, str):
                return probe
            t0 = _estimate_stems(xb, fb, s_mm, float(probe.slips[0] - probe.rise_y) * length_mm)
            candidates = [t for t in (t0 - 1, t0, t0 + 1) if 1 <= t <= MAX_ROW]
        best: tuple[float, float, _Objective, UnitCurve, int] | str = "no row length fits"
        best_sse = np.inf
        for t in candidates:
            c = _curve(model, length_mm, height_mm, s_mm, t, bar_radius_mm)
            if isinstance(c, str):
                if isinstance(best, str):
                    best = c
                continue
            a, x0, obj = _fit_offset(c, xb, fb, length_mm)
            obj.w = np.ones(xb.size)
            sse = obj.scale(x0)[1]
            if sse < best_sse:
                best, best_sse = (a, x0, obj, c, t), sse
        return best

    s_fit = float(spacing_mm)
    got = attempt(s_fit)
    if isinstance(got, str):
        outside = int(Flag.OUTSIDE_HIFI_TABLE) if got.startswith("outside the hifi table") else 0
        return _failed(got, model, spacing_mm, flags | outside, used)
    if fit_spacing:

        def sse(s_mm: float) -> float:
            r = attempt(s_mm)
            return np.inf if isinstance(r, str) else float(r[2].scale(r[1])[1])

        window = (spacing_mm * (1 - SPACING_WINDOW), spacing_mm * (1 + SPACING_WINDOW))
        res = minimize_scalar(sse, bounds=window,
                              method="bounded", options={"xatol": 1e-4 * spacing_mm})  # fmt: skip
        if np.isfinite(res.fun):
            again = attempt(float(res.x))
            if not isinstance(again, str) and res.fun <= sse(s_fit):
                got, s_fit = again, float(res.x)
    a, x0, obj, curve, t = got
    if max_stems is not None and max_stems < t:
        # only the first max_stems cycles: up to where stem max_stems + 1 takes the bar
        keep = xb <= x0 + length_mm * float(curve.slips[max_stems - 1])
        if keep.sum() < MIN_BINS:
            return _failed(f"too few bins within the first {max_stems} stems", model, s_fit, flags, used)
        a, x0, obj = _fit_offset(curve, xb[keep], fb[keep], length_mm)
        t_used = max_stems
        used = int(np.sum(keep))  # bins (the samples of the rest of the trace are not used)
    else:
        t_used = t
    if not a > 0:
        return _failed("the trace carries no force the model can scale", model, s_fit, flags, used)
    pred = a * obj.model(x0)
    rms = float(np.sqrt(np.mean((obj.fb - pred) ** 2)))
    top = float(np.max(pred))
    frac = rms / top if top > 0 else float("inf")
    if frac > UNEXPLAINED_FRACTION:
        flags |= int(Flag.TRACE_UNEXPLAINED)
    flags |= curve.flags
    if loads is not None and not loads.none:
        near = buckling_fraction(loads, a * length_mm**2, length_mm) > NEAR_BUCKLING_FRACTION
        flags |= int(Flag.NEAR_BUCKLING) if bool(near) else 0
    return TraceFit(
        ei_n_mm2=a * length_mm**2,
        offset_mm=x0,
        spacing_mm=s_fit,
        residual_rms_n=rms,
        residual_fraction=frac,
        samples_used=used,
        stems_used=t_used,
        flags=int(flags),
        error="",
        model=model,
    )
