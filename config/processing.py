"""Settings of the processing core: plot defaults, peak detection, solver choice, quality thresholds.

Units: mm, N, seconds. The top-level Settings holds these four sections as ``plots``, ``peaks``,
``solver`` and ``quality`` (so ``--set plots.length_mm=190`` and ``--set solver.model=hifi`` work);
``ProcessingSettings`` bundles them for code and tests that need only the processing part.
"""

from __future__ import annotations

from typing import Literal

from pydantic import ConfigDict, Field, StrictBool, model_validator
from stemflex.config.base import StrictModel
from stemflex.config.bounds import (
    BAR_FRICTION_MAX,
    DURATION_MAX_S,
    HEAD_MASS_MAX_G,
    LENGTH_MAX_MM,
    STEM_MASS_MAX_G,
    DurationS,
    HeightMm,
    LengthMm,
    SpacingMm,
    Stems,
)


class PlotSettings(StrictModel):
    """Defaults for a plot's geometry (a plot start or the plan can override them) and its automatic end."""

    model_config = ConfigDict(validate_by_name=True, validate_by_alias=True, serialize_by_alias=True)

    length_mm: LengthMm = Field(180.0, description="stem length l, mm")
    height_mm: HeightMm = Field(165.0, description="force bar height h above the stem bases, mm")
    spacing_mm: SpacingMm = Field(24.9, description="stem spacing s along the row, mm")
    stems: Stems | None = Field(None, description="stems in the row t; None: count the peaks", alias="beams")
    idle_end_s: DurationS = Field(
        3.0, description="end a plot after the bar stood still this long (s); 0 disables"
    )
    idle_travel_mm: float = Field(
        2.0, gt=0, le=LENGTH_MAX_MM, description="travel below this counts as standing still, mm"
    )
    min_travel_mm: float = Field(
        10.0, ge=0, le=100 * LENGTH_MAX_MM,
        description="the idle end applies only after the bar has moved this far in the plot, mm",
    )
    max_plot_s: DurationS = Field(
        600.0, description="a plot still open this long ends (flag plot_too_long), s; 0 disables"
    )
    bar_radius_mm: float = Field(
        0.0, ge=0, description="radius of the force bar (a tube), mm; 0: the paper's point bar"
    )
    head_mass_g: float = Field(
        0.0, ge=0, le=HEAD_MASS_MAX_G, description="mass of a stem's head (mean of a weighed sample), g"
    )
    stem_mass_g: float = Field(
        0.0, ge=0, le=STEM_MASS_MAX_G, description="mass of one stem without its head (sample mean), g"
    )
    bar_friction: float = Field(
        0.0, ge=0, le=BAR_FRICTION_MAX, description="Coulomb friction coefficient of the bar on the stems"
    )
    bar_friction_fit: StrictBool = Field(
        False,
        description="fit the bar's friction per plot to its first stem's cycle (exact mode, peaks; "
        "bar_friction is the fallback where the trace does not tell it apart: flag friction_unresolved)",
    )
    zero_correct: bool = Field(
        True, description="subtract each plot's free-bar force (before the bar moves) from its trace"
    )
    tare_due_n: float = Field(
        0.1, gt=0, description="a free-bar force beyond this (N) says a tare is due (status tare_due)"
    )

    @model_validator(mode="after")
    def _height_below_length(self) -> PlotSettings:
        if self.height_mm >= self.length_mm:
            raise ValueError(f"height_mm ({self.height_mm}) must be below length_mm ({self.length_mm})")
        return self


class PeakSettings(StrictModel):
    """How stem peaks are found in Fx against bar travel (scipy.signal.find_peaks)."""

    min_distance_fraction: float = Field(
        0.5, gt=0, le=1, description="minimum distance between two stem peaks, as a fraction of s"
    )
    prominence_noise_factor: float = Field(
        8.0, gt=0, description="a stem's release drop is at least this many noise levels (MAD of 2nd diff.)"
    )
    prominence_fraction: float = Field(
        0.15, ge=0, lt=1, description="and at least this fraction of the plot's largest force"
    )
    flank_fraction: float = Field(
        0.25,
        gt=0,
        le=0.5,
        description="peak value from a quadratic fit of the rising flank over this fraction of s",
    )
    refine: Literal["flank_fit", "max"] = Field(
        "flank_fit", description="flank_fit: fitted flank at the drop (no noise bias); max: largest sample"
    )
    reader: Literal["cycles", "drops"] = Field(
        "cycles",
        description="cycles: every slip (drop or jump up), maximum and release per stem; "
        "drops: the closed-form saw-tooth reader (a 15 % fall after each peak)",
    )
    slip_noise_factor: float = Field(
        4.0, gt=0, description="a slip's jump is at least this many standard deviations of the step (cycles)"
    )
    slip_fraction: float = Field(
        0.005, ge=0, lt=1, description="and at least this fraction of the plot's largest force (cycles)"
    )


class SolverSettings(StrictModel):
    """Which model turns the trace into EI (stemflex.solver.models), and how (the estimator)."""

    model: str = Field(
        "auto", description="solver model: auto (hifi inside its table, else prbm), prbm or hifi"
    )
    estimator: Literal["auto", "peaks", "trace"] = Field(
        "auto",
        description=(
            "auto: trace where exact mode solves the plot, else peaks; peaks: the mean of the first m"
            " stem values (Eq. 19); trace: EI fitted to every sample"
        ),
    )
    peak_value: Literal["model", "max", "release"] = Field(
        "model",
        description="stem value fed to the model: model (hifi the maximum, prbm the release), max, release",
    )
    force_direction: Literal["beam_i", "beam_next", "mean"] = Field(
        "beam_i", description="direction of the stem-to-stem contact force (paper Table 3)"
    )
    height_factor: float = Field(
        1.0, gt=0, description="factor on h (the paper's Fig. 9 correction is 1.0085)"
    )
    loads_approximate_live: StrictBool = Field(
        True,
        description="live, a loads' correction not ready by the plot end's bound: stood in for by the "
        "correction across geometries (flag loads_approximate; a replay computes it); false: no EI "
        "(loads_pending)",
    )
    loads_solve_ahead: StrictBool = Field(
        True,
        description="live, masses or friction declared: solve the open plot every 0.5 s while the bar "
        "travels, so its end finds the loads' reference runs it reads done; false: the end asks for them",
    )


class QualitySettings(StrictModel):
    """Thresholds of the per-plot quality flags (flags never change a result, they qualify it)."""

    min_peaks: int = Field(2, ge=1, description="fewer stem peaks than this (or fewer than u): too_few_peaks")
    peak_spread_max: float = Field(
        0.10, ge=0, description="relative standard deviation of the m peaks above this: peak_spread_high"
    )
    pattern_tolerance: float = Field(
        0.10, ge=0, description="a peak off the model's pattern by more than this x mean: pattern mismatch"
    )
    spacing_tolerance: float = Field(
        0.20, ge=0, description="|estimated/configured spacing - 1| above this: spacing_mismatch"
    )
    noise_max_fraction: float = Field(
        0.05, ge=0, description="noise level above this fraction of the Fx peak: noise_high"
    )
    dropout_s: float = Field(
        0.25,
        gt=0,
        le=DURATION_MAX_S,
        description="no force sample for longer than this inside a plot: dropout (s)",
    )
    backward_tolerance_mm: float = Field(
        2.0, ge=0, description="bar travel going back more than this: encoder_backwards (mm)"
    )
    trace_residual_max: float = Field(
        0.05,
        ge=0,
        description="whole-trace fit: RMS residual above this fraction of the peak: trace_unexplained",
    )
    saturation_n: float | None = Field(
        None, gt=0, description="|force| at or above this: sensor_saturation (N); None: chain checks only"
    )
    zero_offset_max_fraction: float = Field(
        0.05, ge=0, description="free-bar force above this fraction of the Fx peak: zero_offset_high"
    )


class ProcessingSettings(StrictModel):
    """The four processing sections together."""

    plots: PlotSettings = PlotSettings()
    peaks: PeakSettings = PeakSettings()
    solver: SolverSettings = SolverSettings()
    quality: QualitySettings = QualitySettings()
