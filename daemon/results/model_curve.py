"""The model's force curve of a solved plot, as the model and the estimator that solved it see it.

Why: a curve drawn with another model than the one that gave EI (the closed form's over an exact-mode
EI) makes a right result look like a poor fit. So the curve is the solving model's (``result
["model"]``: the closed form ``prbm``, or exact mode ``hifi`` from the exact table's first cycles,
`solver.trace_fit.hifi_unit_curve`) at the result's EI, placed as its estimator placed it: the
whole-trace fit (``estimator = "trace"``) at the travel offset that fit finds on the plot's samples
(the fit of `solver.trace_fit.fit_trace`, run again with the pipeline's arguments); the first m peaks
(``"peaks"``) with the curve's first stem value (the one the model was fed: the maximum or the
release) on the first peak found. With masses or friction, exact mode's unit curve is still the
weightless one: its height is then scaled by the loads' correction of the first peak (an exact-mode
EI with loads drawn weightless stood 12 % over its wheat row's trace). One copy for the page (live
and history) and `stemflex figure`. Units: mm, N, N*mm^2.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

MODEL_NAMES = {"prbm": "closed form (PRBM)", "hifi": "exact mode (hifi)"}
SLIP_TOLERANCE_MM = 1e-6  # the unit curves step 1e-9 l past a slip to keep x rising (< 1e-6 mm)
ESTIMATOR_NAMES = {"trace": "fitted to the whole trace", "peaks": "from the first m peaks"}
# a result's loads: masses per stem (g) and the bar's friction, declared or fitted to the trace
LOAD_FIELDS = ("head_mass_g", "stem_mass_g", "bar_friction", "bar_friction_fitted")


def model_name(model: str | None) -> str:
    return MODEL_NAMES.get(str(model), str(model))


def estimator_name(estimator: str | None) -> str:
    return ESTIMATOR_NAMES.get(str(estimator), str(estimator))


@dataclass(frozen=True)
class SolvedCurve:
    """Fx against bar travel (the frame of the samples and peaks given), and each stem's model peak."""

    x_mm: Array
    fx_n: Array
    peak_x_mm: Array  # (t,) where the curve's stem k takes the value the model was fed
    peak_fx_n: Array
    model: str
    estimator: str
    placed: str  # "trace_fit": at the whole-trace fit's offset; "first_peak": on the first peak found
    notes: list[str] = field(default_factory=list)

    @property
    def label(self) -> str:
        return f"model: {model_name(self.model)}, {estimator_name(self.estimator)}"


def _setting(settings: Any, name: str, default: Any) -> Any:
    """A setting from a settings object (live) or its JSON dict (a log's), or the default."""
    if settings is None:
        return default
    if isinstance(settings, Mapping):
        return settings.get(name, default)
    return getattr(settings, name, default)


def _stem_values(x: Array, f: Array, slips: Array, quantity: str) -> tuple[Array, Array]:
    """Each stem's value on a curve: at its slip (release) or its largest Fx since the previous slip."""
    if quantity != "max":
        return slips.copy(), np.interp(slips, x, f)
    px, pf = np.empty(slips.size), np.empty(slips.size)
    lo = -np.inf
    for k, hi in enumerate(slips):
        inside = np.nonzero((x > lo + SLIP_TOLERANCE_MM) & (x <= hi + SLIP_TOLERANCE_MM))[0]
        if inside.size == 0:
            px[k], pf[k] = hi, float(np.interp(hi, x, f))
        else:
            i = inside[int(np.argmax(f[inside]))]
            px[k], pf[k] = x[i], f[i]
        lo = hi
    return px, pf


def _unit(model: str, estimator: str, geometry: dict[str, float], stems: int, solver: Any,
          radius_mm: float) -> tuple[Array, Array, Array]:  # fmt: skip
    """(y, f, slips) of the model's curve in units of l and EI / l^2 (what the estimator used)."""
    from stemflex.solver import trace_fit

    length, height, spacing = geometry["length_mm"], geometry["height_mm"], geometry["spacing_mm"]
    factor = float(_setting(solver, "height_factor", 1.0))
    if model == "hifi":
        got = trace_fit.hifi_unit_curve(height * factor / length, spacing / length, stems, radius_mm / length)
        if isinstance(got, str):
            raise ValueError(got)
        return got.y, got.f, got.slips
    if model != "prbm":
        raise ValueError(f"no curve for model {model!r} (prbm or hifi)")
    if estimator == "trace":  # the fit's own closed-form curve
        got = trace_fit.prbm_unit_curve(length, height * factor, spacing, stems)
        return got.y, got.f, got.slips
    from stemflex.solver.curve import force_curve

    c = force_curve(length, height, spacing, stems, length**2,
                    force_direction=str(_setting(solver, "force_direction", "beam_i")),
                    height_factor=factor)  # fmt: skip
    return c.x_mm / length, c.fx_n, c.peak_x_mm / length


def _refit(result: Mapping[str, Any], x: Array, f: Array, solver: Any, radius_mm: float,
           found: int) -> Any:  # fmt: skip
    """The whole-trace fit as the pipeline made it (`plot_result._trace_result`): the model's h,
    the row's t, or with t unknown the better of the stems found and the fit's own count."""
    from stemflex.solver.trace_fit import fit_trace

    def fit(count: int | None) -> Any:
        return fit_trace(
            x, f,
            length_mm=float(result["length_mm"]),
            height_mm=float(result["height_mm"]) * float(_setting(solver, "height_factor", 1.0)),
            spacing_mm=float(result["spacing_mm"]),
            stems=count, model=str(result["model"]), bar_radius_mm=radius_mm,
        )  # fmt: skip

    stems = result.get("beams")
    if stems is not None:
        return fit(int(stems))
    best = fit(found) if found > 0 else None
    own = fit(None)
    if best is None or (not own.error and (best.error or own.residual_rms_n < best.residual_rms_n)):
        return own
    return best


def _loads_ratio(result: Mapping[str, Any], model: str, estimator: str, bare_peak_n: float) -> float | None:
    """Where exact mode solved the first m peaks with masses or friction (declared, or the friction
    fitted), the loaded model's first peak at the result's EI is the Fx it was solved from (the fixed
    point EI = EI_0 / C, `solver.loads_exact`), while the unit curve is weightless: the ratio C that
    makes the curve's first peak the loaded one (None: the curve is the model's as it is)."""
    loaded = any(float(result.get(k) or 0.0) for k in LOAD_FIELDS)
    flags = result.get("flags") or []
    taken = model == "hifi" and estimator == "peaks" and "loads_not_modelled" not in flags
    if not (loaded and taken):
        return None
    fx = result.get("fx_peak_n")
    if fx is None or not (np.isfinite(float(fx)) and bare_peak_n > 0):
        return None
    return float(fx) / bare_peak_n


def solved_curve(
    result: Mapping[str, Any],
    peaks_x_mm: Sequence[float] = (),
    *,
    quantity: str | None = None,
    samples_x_mm: ArrayLike | None = None,
    samples_fx_n: ArrayLike | None = None,
    solver: Any = None,
    bar_radius_mm: float = 0.0,
) -> SolvedCurve:
    """The curve of ``result`` (a ``/result`` message) in the frame of ``peaks_x_mm`` and the samples.

    quantity: the stem value the model was fed (the ``/peaks`` message's; default: the maximum for
    exact mode, the release for the closed form); solver: the solver settings (object or dict:
    height_factor, force_direction). Raises ValueError when the model cannot draw this plot."""
    model = str(result.get("model") or "")
    estimator = str(result.get("estimator") or "peaks")
    ei = result.get("ei_n_mm2")
    if ei is None or not np.isfinite(float(ei)):
        raise ValueError("no EI: nothing to draw")
    geometry = {k: float(result[k]) for k in ("length_mm", "height_mm", "spacing_mm")}
    length = geometry["length_mm"]
    quantity = quantity or ("max" if model == "hifi" else "release")
    found = int(result.get("peaks_found") or len(peaks_x_mm))
    notes: list[str] = []
    offset: float | None = None
    stems = result.get("beams")
    if estimator == "trace" and samples_x_mm is not None and samples_fx_n is not None:
        x = np.asarray(samples_x_mm, dtype=float)
        f = np.asarray(samples_fx_n, dtype=float)
        fit = _refit(result, x, f, solver, bar_radius_mm, found)
        if fit.error:
            notes.append(f"whole-trace fit not repeated ({fit.error}): drawn on the first peak")
        else:
            offset, stems = float(fit.offset_mm), int(fit.stems_used) if stems is None else stems
    elif estimator == "trace":
        notes.append("no samples to place the whole-trace fit: drawn on the first peak")
    t_drawn = int(stems) if stems is not None else found
    if t_drawn < 1:
        raise ValueError("no stems: nothing to draw")
    y, unit_f, slips = _unit(model, estimator, geometry, t_drawn, solver, bar_radius_mm)
    scale = float(ei) / length**2
    x_curve, f_curve = np.asarray(y, float) * length, np.asarray(unit_f, float) * scale
    peak_x, peak_f = _stem_values(x_curve, f_curve, np.asarray(slips, float) * length, quantity)
    ratio = _loads_ratio(result, model, estimator, float(peak_f[0]))
    if ratio is not None:
        f_curve, peak_f = f_curve * ratio, peak_f * ratio
        notes.append(f"the masses and friction declared: the weightless curve times their correction of the "
                     f"first peak, {ratio:.3f} (the other stems' shape weightless)")  # fmt: skip
    if offset is not None:
        shift, placed = offset, "trace_fit"
    elif len(peaks_x_mm):
        shift, placed = float(peaks_x_mm[0]) - float(peak_x[0]), "first_peak"
    else:
        raise ValueError("no peak found to place the curve on")
    return SolvedCurve(x_curve + shift, f_curve, peak_x + shift, peak_f, model, estimator, placed, notes)


def used_label(m: int | None, used: int, estimator: str | None) -> str:
    """What the filled peaks are, in words that agree with m: the m peaks averaged, a peak that stands
    for several of the m stems (its cycle holds them: slips hidden in the noise), or, with the
    whole-trace fit, the first m peaks shown but not what EI came from."""
    s = "s" if used != 1 else ""
    if estimator == "trace":
        if m is None or used == m:
            return f"the first m = {used} peak{s} (EI from the whole trace)"
        return f"the first {used} peak{s} found, of m = {m} (EI from the whole trace)"
    if m is None or used == m:
        return f"the m = {used} peak{s} averaged"
    return f"{used} peak{s} averaged, standing for the m = {m} stems"
