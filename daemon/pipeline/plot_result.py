"""A finished plot becomes a result: stems -> m = t + 1 - u -> mean of the first m -> F (Eq. A1) -> EI,
or EI fitted to the whole trace (`solver.estimator`), with the quality flags. Flags qualify a
result, they never hide it. The steps and why: docs/processing.md ("Stems", "The model and the
estimator", "From a plot to its result"). The record it fills: `stemflex.daemon.pipeline.plot_record`.
Units: mm, N, N*mm^2, s.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from stemflex.config.processing import ProcessingSettings
from stemflex.daemon.pipeline.hidden_slips import hidden_count, row_curve
from stemflex.daemon.pipeline.peaks import find_stem_peaks
from stemflex.daemon.pipeline.plot_record import (
    DROPOUT,
    ENCODER_BACKWARDS,
    GEOMETRY_INVALID,
    LOADS_APPROXIMATE,
    LOADS_NOT_MODELLED,
    LOADS_PENDING,
    NO_POSITION,
    NO_SAMPLES,
    NOISE_HIGH,
    PEAK_COUNT_MISMATCH,
    PEAK_PATTERN_MISMATCH,
    PEAK_SPREAD_HIGH,
    PLOT_FLAGS,
    PLOT_INTERRUPTED,
    PLOT_TOO_LONG,
    REJECTED_RECORDS,
    SENSOR_SATURATION,
    SLIPS_HIDDEN,
    SOLVER_ERROR,
    SPACING_MISMATCH,
    TARE_IN_PLOT,
    TOO_FEW_PEAKS,
    TRACE_FIT_FAILED,
    TRACE_UNEXPLAINED,
    ZERO_OFFSET_HIGH,
    PlotResult,
    plot_event,
)
from stemflex.daemon.pipeline.stem_cycles import (
    StemCycles,
    find_stem_cycles,
    trace_maximum,
    travel_per_sample,
)
from stemflex.daemon.pipeline.tracker import FinishedPlot
from stemflex.solver import models
from stemflex.solver.flags import flag_names
from stemflex.solver.loads import StemLoads
from stemflex.solver.result import SolveResult

if TYPE_CHECKING:
    from stemflex.solver.trace_fit import TraceFit

__all__ = [  # the record's names stay importable from here, where they always were
    "AUTO_MODELS",
    "BENIGN_REJECTIONS",
    "DROPOUT",
    "ENCODER_BACKWARDS",
    "GEOMETRY_INVALID",
    "LOADS_APPROXIMATE",
    "LOADS_NOT_MODELLED",
    "LOADS_PENDING",
    "NOISE_HIGH",
    "NO_POSITION",
    "NO_SAMPLES",
    "PEAK_COUNT_MISMATCH",
    "PEAK_PATTERN_MISMATCH",
    "PEAK_SPREAD_HIGH",
    "PLOT_FLAGS",
    "PLOT_INTERRUPTED",
    "PLOT_TOO_LONG",
    "REJECTED_RECORDS",
    "SENSOR_SATURATION",
    "SLIPS_HIDDEN",
    "SOLVER_ERROR",
    "SPACING_MISMATCH",
    "TARE_IN_PLOT",
    "TOO_FEW_PEAKS",
    "TRACE_FIT_FAILED",
    "TRACE_UNEXPLAINED",
    "ZERO_OFFSET_HIGH",
    "ModelChoice",
    "PlotResult",
    "compute_plot_result",
    "effective_estimator",
    "expected_pattern",
    "plot_event",
    "read_stems",
]

AUTO_MODELS = ("hifi", "prbm")  # solver.model = "auto": the first that solves the plot

# the device's own status lines are expected, not a data problem
BENIGN_REJECTIONS = frozenset({"status_line", "empty_line"})


class _SolveKey(NamedTuple):
    """A solve's inputs but its EI or peak force, hashable (the kept unit solves are found by it):
    ``rows`` is t, or each row's stem count as (dtype, *counts)."""

    model: str
    length_mm: float
    height_mm: float
    spacing_mm: float
    rows: int | tuple[str | int, ...] | None
    force_direction: str
    height_factor: float
    bar_radius_mm: float
    loads: StemLoads | None


def _solve(
    settings: ProcessingSettings,
    plot: FinishedPlot,
    stems: int | np.ndarray | None,
    model: str | None = None,
    **load: float,
) -> SolveResult:
    """The model's solve of this plot's row (``stems``: t, None for a row taken long enough, or an
    array of rows) at the given ``ei_n_mm2`` or ``fx_peak_n``; the geometry-only one is kept."""
    g = plot.geometry
    s = settings.solver
    rows = (stems.dtype.str, *stems.tolist()) if isinstance(stems, np.ndarray) else stems
    chosen = model or s.model
    # the geometry-only solve (EI = 1, whose forces scale away) is weightless: a gram on a stem of
    # EI 1 N*mm^2 would be far past buckling
    geometry_only = load == {"ei_n_mm2": 1.0}
    loads = None if geometry_only else _loads_for(plot, lambda: models.MODELS.get(chosen))
    key = _SolveKey(
        chosen, g.length_mm, g.height_mm, g.spacing_mm, rows, s.force_direction, s.height_factor,
        settings.plots.bar_radius_mm, loads,
    )  # fmt: skip
    if geometry_only:  # the same for every plot of a session
        return _unit_solve(key, stems)
    return _solve_key(key, stems, load)


def _solve_key(key: _SolveKey, stems: int | np.ndarray | None, load: dict[str, float]) -> SolveResult:
    model, length_mm, height_mm, spacing_mm, _, force_direction, height_factor, radius, loads = key
    return models.solve(
        model,
        length_mm=length_mm,
        height_mm=height_mm,
        spacing_mm=spacing_mm,
        stems=stems,
        force_direction=force_direction,
        height_factor=height_factor,
        errors="mark",
        **({"bar_radius_mm": radius} if radius else {}),
        **({"loads": loads} if loads is not None else {}),
        **load,
    )


@functools.cache
def _takes_loads(fn: Callable[..., Any]) -> bool:
    """Whether a solver function accepts ``loads=`` (a StemLoads)."""
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False
    return "loads" in params


def _loads_for(plot: FinishedPlot, solver: Callable[[], Callable[..., Any] | None]) -> StemLoads | None:
    """The plot's loads to hand to ``solver()``: None when none are given (today's results, the
    call unchanged) or when that solver does not take them (the plot is then flagged
    loads_not_modelled by ``_mark_loads``)."""
    if plot.loads.none:
        return None
    fn = solver()
    return plot.loads if fn is not None and _takes_loads(fn) else None


def _mark_loads(result: PlotResult, solver: Callable[..., Any] | None) -> None:
    """Record the loads the solve was given; flag a plot whose loads its solver could not take."""
    plot = result.plot
    if plot.loads.none:
        return
    if solver is not None and _takes_loads(solver):
        result.solve_loads = plot.loads
    else:
        result.flag(LOADS_NOT_MODELLED)


_UNIT_SOLVES: dict[_SolveKey, SolveResult] = {}
_UNIT_SOLVES_MAX = 256


def _unit_solve(key: _SolveKey, stems: int | np.ndarray | None) -> SolveResult:
    """The solve at EI = 1 of one geometry, kept: a session's plots share their geometry, and a
    model's answer depends on nothing else (each kept result is only read, never changed)."""
    solved = _UNIT_SOLVES.get(key)
    if solved is None:
        if len(_UNIT_SOLVES) >= _UNIT_SOLVES_MAX:
            _UNIT_SOLVES.clear()
        solved = _UNIT_SOLVES[key] = _solve_key(key, stems, {"ei_n_mm2": 1.0})
    return solved


def expected_pattern(
    settings: ProcessingSettings, plot: FinishedPlot, stems: int, model: str | None = None
) -> np.ndarray:
    """The model's peaks of a row of ``stems`` stems relative to the first (EI cancels): stem k is
    frontmost with stems - k + 1 stems ahead of the bar, so m ones, then the decreasing end of the row.
    Exact mode: each stem's largest force over its own cycle (`trace_fit.cycle_maxima`), which in a
    dense row is below the first-cycle peak of the stems from it on (its force falls before its slip)."""
    if (model or settings.solver.model) == "hifi":
        visible = _visible_maxima(settings, plot, stems)
        if visible is not None:
            return visible
    solved = _solve(settings, plot, np.arange(stems, 0, -1), model, ei_n_mm2=1.0)
    return solved.fx_peak_n / solved.fx_peak_n[0]


def _visible_maxima(settings: ProcessingSettings, plot: FinishedPlot, stems: int) -> np.ndarray | None:
    """Exact mode's stems' maxima relative to the first, from the table's whole-row curve (weightless:
    heads and friction move them by a few hundredths, inside the pattern's tolerance); None outside."""
    from stemflex.solver.trace_fit import cycle_maxima

    curve = row_curve(settings, plot, stems)
    if curve is None:
        return None
    peaks = cycle_maxima(curve)
    return peaks / peaks[0] if np.all(np.isfinite(peaks)) and peaks[0] > 0 else None


PATTERN_NOISE = 3.0  # a stem's value read within this many noise levels (a short cycle's cap fit)


def _fits_pattern(
    settings: ProcessingSettings,
    plot: FinishedPlot,
    peaks_n: np.ndarray,
    mean: float,
    stems: int,
    model: str | None = None,
    noise_n: float = 0.0,
) -> bool:
    """Each found peak within pattern_tolerance (relative to the mean) of the model's pattern, and
    within PATTERN_NOISE noise levels of it beyond that: at a wheat row's 0.02 N (8 % of its first
    peak) the later stems' maxima, 0.07-0.15 N, scatter by more than the tolerance, and good rows read
    as doubtful (34 of 100 recorded plots)."""
    if peaks_n.size < 2 or not mean > 0:
        return True
    expected = expected_pattern(settings, plot, stems, model)[: peaks_n.size]
    if not np.all(np.isfinite(expected)):
        return True  # the solver flags what it cannot solve
    noise = noise_n if np.isfinite(noise_n) else 0.0
    allowed = settings.quality.pattern_tolerance + PATTERN_NOISE * noise / mean
    return bool(np.all(np.abs(peaks_n / mean - expected) <= allowed))


def read_stems(x_mm: np.ndarray, plot: FinishedPlot, settings: ProcessingSettings) -> StemCycles:
    """The stems of the plot's trace with the configured reader (``peaks.reader``)."""
    g = plot.geometry
    if settings.peaks.reader == "cycles":
        return find_stem_cycles(x_mm, plot.force_n, plot.force_t_s, g.spacing_mm, settings.peaks, g.stems)
    p = find_stem_peaks(x_mm, plot.force_n, plot.force_t_s, g.spacing_mm, settings.peaks)
    # the saw-tooth reader knows one value per stem: its maximum is its release
    return StemCycles(
        release_index=p.index,
        release_x_mm=p.x_mm,
        release_t_s=p.t_s,
        release_fx_n=p.fx_n,
        max_index=p.index,
        max_x_mm=p.x_mm,
        max_t_s=p.t_s,
        max_fx_n=p.fx_n,
        step_n=np.full(len(p), np.nan),
        noise_n=p.noise_n,
        threshold_n=p.prominence_n,
        min_distance_mm=p.min_distance_mm,
    )


def effective_estimator(configured: str, model: str, loads_given: bool = False) -> str:
    """The estimator a plot is solved with: ``auto`` is the whole-trace fit where exact mode solves
    the plot without loads given, else the first m peaks (why: docs/processing.md, "The model and the
    estimator")."""
    if configured != "auto":
        return configured
    return "trace" if model == "hifi" and not loads_given else "peaks"


def _quantity(settings: ProcessingSettings, model: str) -> str:
    """The stem value the model is fed: exact mode's table holds maxima, the PRBM models the release."""
    chosen = settings.solver.peak_value
    if chosen != "model":
        return chosen
    return "max" if model == "hifi" else "release"


def _pick_model(settings: ProcessingSettings, plot: FinishedPlot) -> ModelChoice:
    """The configured model, or for ``auto`` the first of AUTO_MODELS that solves this geometry. u
    comes from the row taken long enough (stems None), except for exact mode, whose table answers
    only rows it covers (the configured t)."""
    configured = settings.solver.model
    candidates = AUTO_MODELS if configured == "auto" else (configured,)
    for model in candidates:
        stems = plot.geometry.stems if model == "hifi" else None
        solved = _solve(settings, plot, stems, model, ei_n_mm2=1.0)
        if not solved.error[0] or model == candidates[-1]:
            return ModelChoice(model, solved)
    raise AssertionError("unreachable")


def _quality_of_samples(result: PlotResult, plot: FinishedPlot, settings: ProcessingSettings) -> None:
    """The flags of the samples themselves: how the plot ended, gaps, rejected records, saturation,
    tares, and the bar's travel (none, or going backwards)."""
    q = settings.quality
    if plot.end_reason in ("interrupted", "source_lost"):
        result.flag(PLOT_INTERRUPTED)
    if plot.end_reason == "max_duration":
        result.flag(PLOT_TOO_LONG)
    if plot.gaps:
        result.flag(DROPOUT)
    if plot.force_t_s.size >= 2 and float(np.max(np.diff(plot.force_t_s))) > q.dropout_s:
        result.flag(DROPOUT)
    if any(n for reason, n in plot.rejections.items() if reason not in BENIGN_REJECTIONS):
        result.flag(REJECTED_RECORDS)
    if plot.saturated:
        result.flag(SENSOR_SATURATION)
    if plot.tares:
        result.flag(TARE_IN_PLOT)
    top = float(np.max(np.abs(plot.force_n))) if plot.force_n.size else 0.0
    if q.saturation_n is not None and top >= q.saturation_n:
        result.flag(SENSOR_SATURATION)
    if plot.position_mm.size == 0:
        result.flag(NO_POSITION)
    elif plot.position_mm.size >= 2:
        back = np.maximum.accumulate(plot.position_mm) - plot.position_mm
        if float(np.max(back)) > q.backward_tolerance_mm:
            result.flag(ENCODER_BACKWARDS)


class ModelChoice(NamedTuple):
    """The model a plot is solved with and its geometry-only solve (EI = 1 N*mm^2: u, and the error
    text where the geometry does not solve)."""

    model: str
    geometry_only: SolveResult


class _FirstM(NamedTuple):
    """The stems the estimate takes: t (the stems found where no plan gives it), the stem values fed
    to the model (N), the mean of the first m (N), the peaks averaged, and the trace's maximum that
    stands for them where no stem was found (NaN otherwise)."""

    stems: int
    values: np.ndarray
    mean: float
    used: int
    whole: float


def compute_plot_result(plot: FinishedPlot, settings: ProcessingSettings) -> PlotResult:
    """The result of one plot (pure: same plot and settings, same result, bit for bit). The steps, in
    order: docs/processing.md ("From a plot to its result")."""
    result = PlotResult(
        plot=plot, peaks=None, model=settings.solver.model, estimator=settings.solver.estimator
    )
    _quality_of_samples(result, plot, settings)
    plot = _zero_corrected(plot, settings)  # the trace as solved; the result keeps it as measured
    if _ends_early(result, plot):
        return result
    x = plot.position_at_force()
    peaks = result.peaks = read_stems(x, plot, settings)
    choice = _choose_model(result, plot, settings)
    if choice.geometry_only.error[0]:
        return _solver_failed(result, choice.geometry_only)
    u_row = int(choice.geometry_only.u[0])
    first = _first_m(result, plot, peaks, x, u_row, settings)
    hidden = 0 if first is None else _hidden_slips(result, plot, peaks, first, settings)
    _flag_count(result, plot, len(peaks) + peaks.beyond_t, u_row, settings, hidden)
    if first is None:
        return result
    _flag_stems(result, plot, peaks, first, choice.model, settings)
    if result.estimator == "trace" and _estimate_from_trace(result, plot, x, first, choice.model, settings):
        return result
    if plot.fits_friction(settings.plots.bar_friction_fit):
        fitted = _fitted_friction(result, plot, x, first, choice.model, settings)
        if fitted is None:
            return result
        plot = fitted
    return _estimate_from_peaks(result, plot, first, choice.model, settings)


def _fitted_friction(
    result: PlotResult, plot: FinishedPlot, x_mm: np.ndarray, first: _FirstM, model: str,
    settings: ProcessingSettings,
) -> FinishedPlot | None:  # fmt: skip
    """``plots.bar_friction_fit``: the plot at the friction fitted to its trace (`friction_step`)."""
    from stemflex.daemon.pipeline.friction_step import fit_plot_friction

    def ei_at(p: FinishedPlot) -> float:
        solved = _solve(settings, p, first.stems, model, fx_peak_n=first.mean)
        return math.nan if solved.error[0] else float(solved.ei_n_mm2[0])

    return fit_plot_friction(result, plot, x_mm, first.stems, model, ei_at)


def _zero_corrected(plot: FinishedPlot, settings: ProcessingSettings) -> FinishedPlot:
    """The trace less the bar's own free-bar force (``plots.zero_correct``): a forgotten tare (a
    drifting zero) does not move EI (docs/processing.md)."""
    zero = plot.zero_offset_n
    if settings.plots.zero_correct and zero is not None and zero != 0.0:
        return dataclasses.replace(plot, force_n=plot.force_n - zero)
    return plot


def _ends_early(result: PlotResult, plot: FinishedPlot) -> bool:
    """Flag a plot nothing can be read from (its geometry invalid, no force samples, no bar travel
    to place stems by); True when it ends there."""
    problem = plot.geometry.problem()
    if problem:
        result.flag(GEOMETRY_INVALID)
        result.error = problem
        return True
    if plot.force_n.size == 0:
        result.flag(NO_SAMPLES)
        result.flag(TOO_FEW_PEAKS)
        return True
    if plot.position_mm.size == 0:  # stems are placed by travel: without it there are no peaks
        result.flag(TOO_FEW_PEAKS)
        result.error = "no bar travel samples in the plot"
        return True
    return False


def _choose_model(result: PlotResult, plot: FinishedPlot, settings: ProcessingSettings) -> ModelChoice:
    """The model, then the estimator and the stem value that follow from it, recorded in the result."""
    choice = _pick_model(settings, plot)
    result.model = choice.model
    loads_given = not plot.loads.none or plot.fits_friction(settings.plots.bar_friction_fit)
    result.estimator = effective_estimator(settings.solver.estimator, choice.model, loads_given)
    result.quantity = _quantity(settings, choice.model)
    return choice


def _hidden_slips(
    result: PlotResult, plot: FinishedPlot, peaks: StemCycles, first: _FirstM, settings: ProcessingSettings
) -> int:
    """How many of the declared t stems' slips exact mode says the reader cannot see (`hidden_slips`);
    0 where that is not known: t not given, as many found, not exact mode's maxima, outside its table."""
    stems = plot.geometry.stems
    if stems is None or len(peaks) >= stems or result.quantity != "max" or result.model != "hifi":
        return 0
    if settings.peaks.reader != "cycles" or not first.mean > 0:
        return 0
    curve = row_curve(settings, plot, stems)
    return 0 if curve is None else hidden_count(curve, first.mean, peaks.threshold_n)


def _flag_count(
    result: PlotResult,
    plot: FinishedPlot,
    found: int,
    u_row: int,
    settings: ProcessingSettings,
    hidden: int = 0,
) -> None:
    """Flag too few stems found (fewer than quality.min_peaks or than the u a row needs) or, t given,
    a count other than t; where t is given and the stems not found are those whose slips exact mode
    puts below the reader's threshold (``hidden``), slips_hidden instead (docs/processing.md)."""
    stems_given = plot.geometry.stems
    if stems_given is not None and hidden > 0 and stems_given - hidden <= found < stems_given:
        result.flag(SLIPS_HIDDEN)
        return
    stems = stems_given if stems_given is not None else found
    if (
        found < settings.quality.min_peaks
        or found < min(u_row, stems)
        or (stems_given is None and found < u_row)
    ):
        result.flag(TOO_FEW_PEAKS)
    if stems_given is not None and found != stems_given:
        result.flag(PEAK_COUNT_MISMATCH)


def _first_m(
    result: PlotResult, plot: FinishedPlot, peaks: StemCycles, x_mm: np.ndarray, u_row: int,
    settings: ProcessingSettings,
) -> _FirstM | None:  # fmt: skip
    """u (from the geometry alone, capped by t), m = t + 1 - u and the mean of the first m stems'
    values, recorded in the result; None when there is nothing to estimate from (no stem found, and
    neither the trace's maximum nor the whole-trace fit to stand for them): u and m then recorded."""
    g = plot.geometry
    found = len(peaks)
    stems = g.stems if g.stems is not None else found
    # no slip found (all below the noise) in a row of t stems: the trace's maximum stands for the first m
    whole = math.nan
    if found == 0 and g.stems is not None and result.quantity == "max":
        whole = trace_maximum(x_mm, plot.force_n, g.spacing_mm, settings.peaks)
    if found == 0 and result.estimator == "peaks" and not math.isfinite(whole):
        result.u = min(u_row, g.stems) if g.stems is not None else u_row
        result.m = g.stems + 1 - result.u if g.stems is not None else None
        return None
    u = min(u_row, max(stems, 1))
    m = max(stems, 1) + 1 - u
    result.u, result.m = u, m
    values = peaks.values(result.quantity)
    used = min(m, found)
    counts = _stems_per_cycle(peaks, plot, x_mm, g.stems) if g.stems is not None and found < g.stems else None
    if counts is not None:  # the first m stems of the row, each cycle standing for the stems it holds
        slots = np.repeat(np.arange(found), counts)[:m]
        used = int(slots[-1]) + 1
        mean = float(np.mean(values[slots]))
    elif math.isfinite(whole):
        mean = whole
    else:
        mean = float(np.mean(values[:used])) if used else math.nan
    result.used = used
    if used or math.isfinite(whole):
        result.fx_peak_n = mean
    return _FirstM(stems, values, mean, used, whole)


def _flag_stems(
    result: PlotResult, plot: FinishedPlot, peaks: StemCycles, first: _FirstM, model: str,
    settings: ProcessingSettings,
) -> None:  # fmt: skip
    """The quality of the stems read: their spread, their pattern against the model's, the spacing
    they show, the noise and the free-bar force relative to their mean."""
    q = settings.quality
    values, mean, used, stems = first.values, first.mean, first.used, first.stems
    if used >= 2:
        result.spread = float(np.std(values[:used], ddof=1) / mean) if mean > 0 else math.inf
        if result.spread > q.peak_spread_max:
            result.flag(PEAK_SPREAD_HIGH)
    if used and not _fits_pattern(settings, plot, values[:stems], mean, stems, model, peaks.noise_n):
        result.flag(PEAK_PATTERN_MISMATCH)
    if len(peaks) >= 2:  # the slips are s apart; a maximum before its slip (a head's) is not
        steps = np.diff(peaks.release_x_mm)
        steps = steps[steps > 0]  # not across an encoder reset (a device replugged mid-plot)
        result.spacing_estimated_mm = float(np.median(steps)) if steps.size else math.nan
        if not abs(result.spacing_estimated_mm / plot.geometry.spacing_mm - 1.0) <= q.spacing_tolerance:
            result.flag(SPACING_MISMATCH)
    if math.isfinite(peaks.noise_n) and mean > 0 and peaks.noise_n > q.noise_max_fraction * mean:
        result.flag(NOISE_HIGH)
    zero = plot.zero_offset_n
    if zero is not None and mean > 0 and abs(zero) > q.zero_offset_max_fraction * mean:
        result.flag(ZERO_OFFSET_HIGH)


def _estimate_from_trace(
    result: PlotResult, plot: FinishedPlot, x_mm: np.ndarray, first: _FirstM, model: str,
    settings: ProcessingSettings,
) -> bool:  # fmt: skip
    """The whole-trace estimate; False when its fit failed where ``auto`` chose it (the first m peaks
    are then used, flagged trace_fit_failed)."""
    found = 0 if result.peaks is None else len(result.peaks)
    fallback = settings.solver.estimator == "auto" and (found > 0 or math.isfinite(first.whole))
    stems = first.stems if first.stems > 0 else plot.geometry.stems
    if _trace_result(result, x_mm, settings, model, stems, fallback, plot):
        return True
    result.estimator = "peaks"
    result.flag(TRACE_FIT_FAILED)
    return False


def _estimate_from_peaks(
    result: PlotResult, plot: FinishedPlot, first: _FirstM, model: str, settings: ProcessingSettings
) -> PlotResult:
    """F and EI from the mean of the first m stems (Eq. A1), with the solver's flags."""
    solved = _solve(settings, plot, first.stems, model, fx_peak_n=first.mean)
    _mark_loads(result, models.MODELS.get(model))
    if solved.error[0]:
        return _solver_failed(result, solved)
    result.f_peak_n = float(solved.f_peak_n[0])
    result.ei_n_mm2 = float(solved.ei_n_mm2[0])
    for name in flag_names(int(solved.flags[0])):
        result.flag(name)
    return result


def _stems_per_cycle(
    peaks: StemCycles, plot: FinishedPlot, x_mm: np.ndarray, stems: int
) -> np.ndarray | None:
    """t from the plan and fewer stems found (noise hides slips): how many stems each found cycle
    holds, by the row's spacing s (the rule: docs/processing.md, "Stems", step 7). None when there
    is nothing to count (no stem found, no spacing, no travel)."""
    found = len(peaks)
    s = plot.geometry.spacing_mm
    slips = peaks.release_x_mm
    if found == 0 or not s > 0 or not np.all(np.isfinite(slips)):
        return None
    counts = np.ones(found, dtype=np.int64)
    counts[1:] = np.maximum(np.rint(np.diff(slips) / s), 1).astype(np.int64)
    fx = plot.force_n
    per = travel_per_sample(x_mm)
    n = int(np.clip(round(s / per), 1, fx.size)) if np.isfinite(per) else 1
    c = np.concatenate(([0.0], np.cumsum(fx)))
    mean = (c[n:] - c[:-n]) / n  # over a spacing's samples, the window starting at each sample
    noise = peaks.noise_n if np.isfinite(peaks.noise_n) else 0.0
    carries = np.nonzero(mean >= max(0.1 * float(np.max(mean)), 4.0 * noise / np.sqrt(n)))[0]
    end_mm = float(x_mm[carries[-1] + n // 2]) if carries.size else float(slips[-1])
    after = int(np.clip(np.rint((end_mm - slips[-1]) / s), 0, max(stems - int(counts.sum()), 0)))
    counts[0] = max(stems - after - int(counts[1:].sum()), 1)
    return counts


def _trace_result(
    result: PlotResult,
    x_mm: np.ndarray,
    settings: ProcessingSettings,
    model: str,
    stems: int | None,
    fallback: bool = False,
    plot: FinishedPlot | None = None,
) -> bool:
    """EI fitted to every sample of the trace (`stemflex.solver.trace_fit`); the model's own peak at
    that EI fills fx_peak_n / f_peak_n, the fit's RMS residual (relative to the peak) is the quality
    figure, and a residual above ``quality.trace_residual_max`` is flagged ``trace_unexplained``.

    False when the fit failed and ``fallback`` is asked: then nothing but the error text (``whole-trace
    fit: ...``) is set, and the caller solves the first m peaks instead. Otherwise True (a failed fit
    is then the plot's ``solver_error``)."""
    try:
        from stemflex.solver.trace_fit import fit_trace  # type: ignore[import-not-found,unused-ignore]
    except ImportError:
        error = "the whole-trace estimator (stemflex.solver.trace_fit) is not installed"
        return _fit_failed(result, error, fallback)
    plot = plot if plot is not None else result.plot  # the trace as solved (its zero corrected)
    g = plot.geometry
    loads = _loads_for(plot, lambda: fit_trace)
    _mark_loads(result, fit_trace)
    with_loads: dict[str, Any] = {"loads": loads} if loads is not None else {}

    def fit_with(count: int | None) -> TraceFit:
        return fit_trace(
            x_mm,
            plot.force_n,
            length_mm=g.length_mm,
            height_mm=g.height_mm * settings.solver.height_factor,  # the model's h, as every solve's
            spacing_mm=g.spacing_mm,
            stems=count,
            model=model,
            bar_radius_mm=settings.plots.bar_radius_mm,
            **with_loads,
        )

    fit = fit_with(stems)
    if g.stems is None and stems is not None:
        # t unknown: the stems found, or the fit's own count from the span of the trace, whichever
        # explains the trace better (noise hides slips: the count found is then short)
        own = fit_with(None)
        if not own.error and (fit.error or own.residual_rms_n < fit.residual_rms_n):
            fit, stems = own, int(own.stems_used)
    if fit.error:
        return _fit_failed(result, str(fit.error), fallback, int(fit.flags))
    for name in flag_names(int(fit.flags)):
        result.flag(name)
    result.fit_residual = float(fit.residual_fraction)
    result.ei_n_mm2 = float(fit.ei_n_mm2)
    if not fit.residual_fraction <= settings.quality.trace_residual_max:
        result.flag(TRACE_UNEXPLAINED)
    solved = _solve(settings, plot, stems, model, ei_n_mm2=result.ei_n_mm2)
    if not solved.error[0]:
        result.fx_peak_n = float(solved.fx_peak_n[0])
        result.f_peak_n = float(solved.f_peak_n[0])
    return True


def _fit_failed(result: PlotResult, error: str, fallback: bool, flags: int = 0) -> bool:
    if fallback:
        result.error = f"whole-trace fit: {error}"
        return False
    for name in flag_names(flags):
        result.flag(name)
    result.flag(SOLVER_ERROR)
    result.error = error
    return True


def _solver_failed(result: PlotResult, solved: SolveResult) -> PlotResult:
    """The model could not solve the plot: flagged, with the model's own flags saying why (e.g.
    outside_hifi_table) and its error text."""
    result.flag(SOLVER_ERROR)
    for name in flag_names(int(solved.flags[0])):
        result.flag(name)
    result.error = str(solved.error[0])
    return result
