"""A finished plot becomes a result: peaks -> m = t + 1 - u -> mean of the first m -> F (Eq. A1) -> EI.

Also the spacing estimated from the peaks' travel, and the quality flags (stable snake_case names,
the solver's flag names included). Flags qualify a result, they never hide it: EI is computed
whenever there is at least one peak and the geometry solves. Units: mm, N, N*mm^2, s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from stemflex.config.processing import ProcessingSettings
from stemflex.daemon.pipeline.output_topics import PeaksMessage, PlotEvent, ResultMessage
from stemflex.daemon.pipeline.peaks import StemPeaks, find_stem_peaks
from stemflex.daemon.pipeline.plot_row import PlotRow, plot_row
from stemflex.daemon.pipeline.tracker import FinishedPlot, PlotGeometry
from stemflex.solver import models
from stemflex.solver.flags import flag_names

# the plot's own flags (the solver's names are added as they come: deflection_over_50deg, ...)
TOO_FEW_PEAKS = "too_few_peaks"
PEAK_COUNT_MISMATCH = "peak_count_mismatch"  # t given and a different number of peaks found
PEAK_PATTERN_MISMATCH = "peak_pattern_mismatch"  # not m equal peaks then decreasing
PEAK_SPREAD_HIGH = "peak_spread_high"
SPACING_MISMATCH = "spacing_mismatch"
NOISE_HIGH = "noise_high"
DROPOUT = "dropout"  # a gap in the force samples, or a source gap inside the plot
SENSOR_SATURATION = "sensor_saturation"  # at quality.saturation_n, or beyond the decoder's range
ENCODER_BACKWARDS = "encoder_backwards"
NO_POSITION = "no_position"  # no bar travel samples: peaks cannot be placed, no idle end
NO_SAMPLES = "no_samples"
REJECTED_RECORDS = "rejected_records"  # the chain rejected records during the plot
TARE_IN_PLOT = "tare_in_plot"
PLOT_INTERRUPTED = "plot_interrupted"  # ended by shutdown or by the source going away
PLOT_TOO_LONG = "plot_too_long"  # still open after plots.max_plot_s: ended by the pipeline
GEOMETRY_INVALID = "geometry_invalid"
SOLVER_ERROR = "solver_error"

# the device's own status lines are expected, not a data problem
BENIGN_REJECTIONS = frozenset({"status_line", "empty_line"})

PLOT_FLAGS = (
    TOO_FEW_PEAKS,
    PEAK_COUNT_MISMATCH,
    PEAK_PATTERN_MISMATCH,
    PEAK_SPREAD_HIGH,
    SPACING_MISMATCH,
    NOISE_HIGH,
    DROPOUT,
    SENSOR_SATURATION,
    ENCODER_BACKWARDS,
    NO_POSITION,
    NO_SAMPLES,
    REJECTED_RECORDS,
    TARE_IN_PLOT,
    PLOT_INTERRUPTED,
    PLOT_TOO_LONG,
    GEOMETRY_INVALID,
    SOLVER_ERROR,
)


@dataclass
class PlotResult:
    """Everything the CSV row and the /peaks and /result messages hold (NaN / None when unknown)."""

    plot: FinishedPlot
    peaks: StemPeaks | None
    u: int | None = None
    m: int | None = None
    used: int = 0  # peaks averaged (m, or fewer when fewer were found)
    fx_peak_n: float = math.nan
    f_peak_n: float = math.nan
    ei_n_mm2: float = math.nan
    spacing_estimated_mm: float = math.nan
    spread: float = math.nan  # relative standard deviation of the averaged peaks
    model: str = "prbm"
    error: str = ""
    flags: list[str] = field(default_factory=list)

    def flag(self, name: str) -> None:
        if name not in self.flags:
            self.flags.append(name)

    @property
    def peaks_found(self) -> int:
        return 0 if self.peaks is None else len(self.peaks)

    def result_message(self) -> ResultMessage:
        g = self.plot.geometry
        return ResultMessage(
            plot_id=self.plot.plot_id,
            length_mm=g.length_mm,
            height_mm=g.height_mm,
            spacing_mm=g.spacing_mm,
            spacing_estimated_mm=_num(self.spacing_estimated_mm),
            beams=g.beams,
            peaks_found=self.peaks_found,
            u=self.u,
            m=self.m,
            fx_peak_n=_num(self.fx_peak_n),
            f_peak_n=_num(self.f_peak_n),
            ei_n_mm2=_num(self.ei_n_mm2),
            noise_n=None if self.peaks is None else _num(self.peaks.noise_n),
            spread=_num(self.spread),
            model=self.model,
            flags=list(self.flags),
            error=self.error,
            end_reason=self.plot.end_reason,
        )

    def start_message(self) -> PlotEvent:
        p = self.plot
        return plot_event("start", p.plot_id, p.start_mono_ns, p.start_wall_ns, "", p.geometry, 0)

    def end_message(self) -> PlotEvent:
        p = self.plot
        return plot_event(
            "end", p.plot_id, p.end_mono_ns, p.end_wall_ns, p.end_reason, p.geometry, int(p.force_n.size)
        )

    def row(self, mcap_file: str) -> PlotRow:
        """The plots.csv row (typed), from the messages the plot's end logs."""
        return plot_row(
            self.start_message(), self.end_message(), self.peaks_message(), self.result_message(),
            self.plot.extra, mcap_file,
        )  # fmt: skip

    def peaks_message(self) -> PeaksMessage:
        p = self.peaks
        return PeaksMessage(
            plot_id=self.plot.plot_id,
            x_mm=[] if p is None else [_num(v) for v in p.x_mm],
            fx_n=[] if p is None else [_num(v) for v in p.fx_n],
            t_s=[] if p is None else [_num(v) for v in p.t_s],
            used=self.used,
            noise_n=None if p is None else _num(p.noise_n),
            prominence_n=None if p is None else _num(p.prominence_n),
        )


def plot_event(
    event: Literal["start", "end"], plot_id: str, t_mono_ns: int, t_wall_ns: int, reason: str,
    geometry: PlotGeometry, samples: int,
) -> PlotEvent:  # fmt: skip
    """A ``/plot`` message (``samples``: the plot's force samples, 0 at its start)."""
    return PlotEvent(
        event=event,
        plot_id=plot_id,
        t_mono_ns=t_mono_ns,
        t_wall_ns=t_wall_ns,
        reason=reason,
        length_mm=geometry.length_mm,
        height_mm=geometry.height_mm,
        spacing_mm=geometry.spacing_mm,
        beams=geometry.beams,
        samples=samples,
    )


def _num(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _solve(
    settings: ProcessingSettings, plot: FinishedPlot, beams: int | np.ndarray | None, **load: float
) -> Any:
    g = plot.geometry
    s = settings.solver
    return models.solve(
        s.model,
        length_mm=g.length_mm,
        height_mm=g.height_mm,
        spacing_mm=g.spacing_mm,
        beams=beams,
        force_direction=s.force_direction,
        height_factor=s.height_factor,
        errors="mark",
        **load,
    )


def expected_pattern(settings: ProcessingSettings, plot: FinishedPlot, beams: int) -> np.ndarray:
    """The model's peaks of a row of ``beams`` stems relative to the first (EI cancels): stem k is
    frontmost with beams - k + 1 stems ahead of the bar, so m ones, then the decreasing end of the row."""
    ahead = np.arange(beams, 0, -1)
    solved = _solve(settings, plot, ahead, ei_nmm2=1.0)
    return solved.fx_peak_n / solved.fx_peak_n[0]


def _fits_pattern(
    settings: ProcessingSettings, plot: FinishedPlot, peaks_n: np.ndarray, mean: float, beams: int
) -> bool:
    """Each found peak within pattern_tolerance (relative to the mean) of the model's pattern."""
    if peaks_n.size < 2 or not mean > 0:
        return True
    expected = expected_pattern(settings, plot, beams)[: peaks_n.size]
    if not np.all(np.isfinite(expected)):
        return True  # the solver flags what it cannot solve
    return bool(np.all(np.abs(peaks_n / mean - expected) <= settings.quality.pattern_tolerance))


def _quality_of_samples(result: PlotResult, plot: FinishedPlot, settings: ProcessingSettings) -> None:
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


def compute_plot_result(plot: FinishedPlot, settings: ProcessingSettings) -> PlotResult:
    """The result of one plot (pure: same plot and settings, same result, bit for bit)."""
    q = settings.quality
    result = PlotResult(plot=plot, peaks=None, model=settings.solver.model)
    _quality_of_samples(result, plot, settings)
    g = plot.geometry
    problem = g.problem()
    if problem:
        result.flag(GEOMETRY_INVALID)
        result.error = problem
        return result
    if plot.force_n.size == 0:
        result.flag(NO_SAMPLES)
        result.flag(TOO_FEW_PEAKS)
        return result

    if plot.position_mm.size == 0:  # stems are placed by travel: without it there are no peaks
        result.flag(TOO_FEW_PEAKS)
        result.error = "no bar travel samples in the plot"
        return result
    x = plot.position_at_force()
    peaks = find_stem_peaks(x, plot.force_n, plot.force_t_s, g.spacing_mm, settings.peaks)
    result.peaks = peaks
    found = len(peaks)

    # u from the geometry alone (the row taken long enough), then capped by t
    geometry_only = _solve(settings, plot, None, ei_nmm2=1.0)
    if geometry_only.error[0]:
        return _solver_failed(result, geometry_only)
    u_row = int(geometry_only.u[0])
    beams = g.beams if g.beams is not None else found
    if found < q.min_peaks or found < min(u_row, beams) or (g.beams is None and found < u_row):
        result.flag(TOO_FEW_PEAKS)
    if g.beams is not None and found != g.beams:
        result.flag(PEAK_COUNT_MISMATCH)
    if found == 0:
        result.u = min(u_row, g.beams) if g.beams is not None else u_row
        result.m = g.beams + 1 - result.u if g.beams is not None else None
        return result

    u = min(u_row, beams)
    m = beams + 1 - u
    result.u, result.m = u, m
    used = min(m, found)
    result.used = used
    first = peaks.fx_n[:used]
    mean = float(np.mean(first))
    result.fx_peak_n = mean
    if used >= 2:
        result.spread = float(np.std(first, ddof=1) / mean) if mean > 0 else math.inf
        if result.spread > q.peak_spread_max:
            result.flag(PEAK_SPREAD_HIGH)
    if not _fits_pattern(settings, plot, peaks.fx_n[:beams], mean, beams):
        result.flag(PEAK_PATTERN_MISMATCH)
    if found >= 2:
        result.spacing_estimated_mm = float(np.median(np.diff(peaks.x_mm)))
        if abs(result.spacing_estimated_mm / g.spacing_mm - 1.0) > q.spacing_tolerance:
            result.flag(SPACING_MISMATCH)
    if math.isfinite(peaks.noise_n) and mean > 0 and peaks.noise_n > q.noise_max_fraction * mean:
        result.flag(NOISE_HIGH)

    solved = _solve(settings, plot, beams, fx_peak_n=mean)
    if solved.error[0]:
        return _solver_failed(result, solved)
    result.f_peak_n = float(solved.f_peak_n[0])
    result.ei_n_mm2 = float(solved.ei_nmm2[0])
    for name in flag_names(int(solved.flags[0])):
        result.flag(name)
    return result


def _solver_failed(result: PlotResult, solved: Any) -> PlotResult:
    """The model could not solve the plot: flagged, with the model's own flags saying why (e.g.
    outside_hifi_table) and its error text."""
    result.flag(SOLVER_ERROR)
    for name in flag_names(int(solved.flags[0])):
        result.flag(name)
    result.error = str(solved.error[0])
    return result
