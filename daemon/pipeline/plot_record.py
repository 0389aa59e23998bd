"""The record of one plot's result: `PlotResult` (what the CSV row and the /peaks and /result messages
hold), its quality-flag names (stable snake_case; the solver's flag names are added as they come) and
the messages it makes. The computation that fills it is `stemflex.daemon.pipeline.plot_result`.
Units: mm, N, N*mm^2, s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from stemflex.daemon.pipeline.output_topics import PeaksMessage, PlotEvent, ResultMessage
from stemflex.daemon.pipeline.plot_row import PlotRow, plot_row
from stemflex.daemon.pipeline.stem_cycles import StemCycles
from stemflex.daemon.pipeline.tracker import FinishedPlot, PlotGeometry
from stemflex.solver.loads import StemLoads

# the plot's own flags (the solver's names are added as they come: deflection_over_50deg, ...)
TOO_FEW_PEAKS = "too_few_peaks"
PEAK_COUNT_MISMATCH = "peak_count_mismatch"  # t given and a different number of peaks found
# t given, fewer peaks found, as many as exact mode's steps at the slips let the reader see: the
# missing ones are below the noise (the count is not checked against t)
SLIPS_HIDDEN = "slips_hidden"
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
PROCESSING_ERROR = "processing_error"  # computing the plot raised: a row with the error (pipeline.core)
TRACE_UNEXPLAINED = "trace_unexplained"  # the whole-trace fit's residual above quality.trace_residual_max
TRACE_FIT_FAILED = "trace_fit_failed"  # estimator auto: the whole-trace fit failed, the first m peaks used
ZERO_OFFSET_HIGH = "zero_offset_high"  # free-bar force above quality.zero_offset_max_fraction of the peak
LOADS_NOT_MODELLED = "loads_not_modelled"  # masses or friction given, the model does not take them
LOADS_PENDING = "loads_pending"  # live: the loads' correction overran the time bound, a replay applies it
# live: the loads' correction of some nodes overran the time bound and was stood in for by the
# correction across geometries (`loads_surrogate`); a replay computes those nodes
LOADS_APPROXIMATE = "loads_approximate"
# plots.bar_friction_fit: the trace does not tell the friction apart (plots.bar_friction used instead)
FRICTION_UNRESOLVED = "friction_unresolved"

PLOT_FLAGS = (
    TOO_FEW_PEAKS,
    PEAK_COUNT_MISMATCH,
    SLIPS_HIDDEN,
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
    PROCESSING_ERROR,
    TRACE_UNEXPLAINED,
    TRACE_FIT_FAILED,
    ZERO_OFFSET_HIGH,
    LOADS_NOT_MODELLED,
    LOADS_PENDING,
    LOADS_APPROXIMATE,
    FRICTION_UNRESOLVED,
)


@dataclass
class PlotResult:
    """Everything the CSV row and the /peaks and /result messages hold (NaN / None when unknown)."""

    plot: FinishedPlot
    peaks: StemCycles | None
    u: int | None = None
    m: int | None = None
    used: int = 0  # peaks averaged (m, or fewer when fewer were found)
    fx_peak_n: float = math.nan
    f_peak_n: float = math.nan
    ei_n_mm2: float = math.nan
    spacing_estimated_mm: float = math.nan
    spread: float = math.nan  # relative standard deviation of the averaged peaks
    model: str = "prbm"
    estimator: str = "peaks"
    quantity: str = "release"  # the stem value fed to the model: "max" or "release"
    fit_residual: float = math.nan  # whole-trace fit: RMS residual / peak force
    error: str = ""
    flags: list[str] = field(default_factory=list)
    solve_loads: StemLoads | None = None  # the loads handed to the solver (None: none given)
    bar_friction_fitted: float = math.nan  # plots.bar_friction_fit: mu fitted to the trace
    bar_friction_se: float = math.nan  # and its standard error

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
            stems=g.stems,
            peaks_found=self.peaks_found,
            u=self.u,
            m=self.m,
            fx_peak_n=_num(self.fx_peak_n),
            f_peak_n=_num(self.f_peak_n),
            ei_n_mm2=_num(self.ei_n_mm2),
            noise_n=None if self.peaks is None else _num(self.peaks.noise_n),
            spread=_num(self.spread),
            model=self.model,
            estimator=self.estimator,
            fit_residual=_num(self.fit_residual),
            flags=list(self.flags),
            error=self.error,
            end_reason=self.plot.end_reason,
            zero_offset_n=None if self.plot.zero_offset_n is None else _num(self.plot.zero_offset_n),
            attempt=self.plot.attempt,
            head_mass_g=self.plot.loads.head_mass_g,
            stem_mass_g=self.plot.loads.stem_mass_g,
            bar_friction=self.plot.loads.bar_friction,
            bar_friction_fitted=_num(self.bar_friction_fitted),
            bar_friction_se=_num(self.bar_friction_se),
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
        q = self.quantity

        def nums(values: np.ndarray | None) -> list[float | None]:
            return [] if values is None else [_num(v) for v in values]

        return PeaksMessage(
            plot_id=self.plot.plot_id,
            x_mm=nums(None if p is None else p.positions(q)),
            fx_n=nums(None if p is None else p.values(q)),
            t_s=nums(None if p is None else p.times(q)),
            quantity=q,
            max_x_mm=nums(None if p is None else p.max_x_mm),
            max_fx_n=nums(None if p is None else p.max_fx_n),
            release_x_mm=nums(None if p is None else p.release_x_mm),
            release_fx_n=nums(None if p is None else p.release_fx_n),
            used=self.used,
            noise_n=None if p is None else _num(p.noise_n),
            prominence_n=None if p is None else _num(p.threshold_n),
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
        stems=geometry.stems,
        samples=samples,
    )


def _num(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None
