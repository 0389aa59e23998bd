"""plots.bar_friction_fit: the bar's friction fitted to the first stem's cycle (`solver/friction_fit.py`,
`daemon/pipeline/friction_step.py`), its CSV columns, its setting and its fallback.

Truths: the reference's own input (mu, EI, masses of `simulate_row`), never the estimator's output.
The trace is the reference at 16 segments (the fit's cycles are computed at 8: a mesh of its own),
sampled every 0.5 mm with 1 % of the peak as gaussian noise (seeded). Tolerances: on even rows the
study (docs/hifi.md, "Friction from the trace") found the fit within 0.01 of mu up to 5 % noise at
the fit's own mesh; the mesh difference 8 -> 16 segments moves the cycle's shape by less than
0.3 % (the peaks' convergence, docs/hifi.md), worth about 0.02 in mu at the measured sensitivity
(d SSE-minimum / d mu: the maximum moves 0.25 of the cycle per unit mu): 0.03 on mu. EI: 0.66 per
unit mu (the peaks' +22 % at 0.3) times 0.03, plus exact mode's own 0.13 % with loads: 2.5 %.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError
from stemflex.config.processing import PlotSettings, ProcessingSettings, SolverSettings
from stemflex.daemon.pipeline.plot_record import FRICTION_UNRESOLVED, PLOT_FLAGS
from stemflex.daemon.pipeline.plot_result import compute_plot_result
from stemflex.daemon.pipeline.tracker import FinishedPlot, PlotGeometry
from stemflex.daemon.results.plots_csv import COLUMNS, csv_row
from stemflex.solver import exact_table
from stemflex.solver.friction_fit import DeclaredRow, estimate, fit_friction
from stemflex.solver.hifi_row import simulate_row
from stemflex.solver.loads import StemLoads

L_MM, H_MM, S_MM, EI = 800.0, 640.0, 30.0, 40_000.0
HEAD_G, STEM_G = 2.5, 1.0
MU_TOL, EI_TOL = 0.03, 0.025
# with the bar's vertical force: the mesh 8 -> 16 segments turns the force on the bar by at most
# 0.17 deg over a cycle (a lone wheat stem, mu 0.1 and 0.25), 0.003 in mu (d atan(mu) / d mu ~ 1);
# the fit's standard error at 1 % noise is about 0.002: 0.003 + 3 x 0.002 ~ 0.01
MU_TOL_VERTICAL = 0.01
LONE_ROW = DeclaredRow(L_MM, H_MM, S_MM, 1)  # the declared row of the lone stem's trace


def _played(stems: int, mu: float, noise: float = 0.01, seed: int = 3) -> tuple[np.ndarray, ...]:
    """The reference's trace (16 segments) from 20 mm before the first stem, every 0.5 mm, noisy:
    (x mm, Fx N, t s, first slip x mm, first Fx peak N)."""
    sim = simulate_row(L_MM, H_MM, S_MM, stems, EI, segments=16, max_step_mm=4.0,
                       loads=StemLoads(HEAD_G, STEM_G, mu))  # fmt: skip
    x = np.arange(-20.0, float(sim.x_mm[-1]) + 20.0, 0.5)
    xs, fs = np.concatenate([[-20.0], sim.x_mm]), np.concatenate([[0.0], sim.fx_n])
    order = np.argsort(xs, kind="stable")
    f = np.interp(x, xs[order], fs[order], right=0.0)
    f = f + noise * float(sim.fx_peaks_n[0]) * np.random.default_rng(seed).standard_normal(x.size)
    return x, f, (x + 20.0) / 250.0, np.array(float(sim.slip_x_mm[0])), np.array(float(sim.fx_peaks_n[0]))


@pytest.fixture(scope="module")
def lone() -> tuple[np.ndarray, ...]:
    return _played(1, 0.25)


def test_the_fitted_friction_of_a_lone_stem_is_the_references(lone) -> None:
    x, f, _, slip, _ = lone
    fit = fit_friction(x, f, LONE_ROW, slip_x_mm=float(slip), ei_guess_n_mm2=EI,
                       loads=StemLoads(HEAD_G, STEM_G), grid=(0.1, 0.2, 0.3, 0.4))  # fmt: skip
    assert not fit.error and not fit.edge
    assert abs(fit.mu - 0.25) <= MU_TOL
    assert 0 < fit.mu_se < 0.05
    assert abs(fit.front_length_mm / L_MM - 1.0) <= 0.01  # the stem's own length read from its travel


def test_ei_and_mu_jointly_from_the_trace(lone) -> None:
    x, f, _, slip, peak = lone
    loads = StemLoads(HEAD_G, STEM_G, 0.15)  # the declared fallback, not the truth

    def ei_at(mu: float) -> float:
        solved = exact_table.solve(L_MM, H_MM, S_MM, stems=1, fx_peak_n=float(peak), errors="mark",
                                   loads=StemLoads(HEAD_G, STEM_G, mu))  # fmt: skip
        return float(solved.ei_n_mm2[0])

    got = estimate(x, f, LONE_ROW, slip_x_mm=float(slip), loads=loads, ei_at=ei_at)
    assert got.resolved and got.why == ""
    assert abs(got.mu - 0.25) <= MU_TOL
    assert abs(got.ei_n_mm2 / EI - 1.0) <= EI_TOL
    assert abs(ei_at(0.15) / EI - 1.0) > 0.05  # the fallback alone reads EI that far off: the fit matters
    # a bound the fit cannot meet: the fallback's EI, unresolved, and why
    strict = estimate(x, f, LONE_ROW, slip_x_mm=float(slip), loads=loads, ei_at=ei_at, se_max=1e-9)
    assert not strict.resolved and strict.mu == 0.15 and "standard error" in strict.why
    assert strict.ei_n_mm2 == pytest.approx(ei_at(0.15), rel=1e-12)


def test_a_slip_no_front_stem_makes_is_not_fitted(lone) -> None:
    x, f, _, slip, _ = lone
    later = float(slip) * 1.3  # a first stem's slip the reader missed: the next one 30 % further on
    fit = fit_friction(x, np.where(x <= later, f, 0.0), LONE_ROW, slip_x_mm=later, ei_guess_n_mm2=EI,
                       loads=StemLoads(HEAD_G, STEM_G))  # fmt: skip
    assert "not the first stem's slip" in fit.error and math.isnan(fit.mu)


def test_too_short_a_trace_is_an_error_not_a_fit() -> None:
    x = np.linspace(0.0, 5.0, 10)
    fit = fit_friction(x, x, LONE_ROW, slip_x_mm=5.0, ei_guess_n_mm2=EI)
    assert fit.error and math.isnan(fit.mu)


def _uneven_first_cycle(
    lengths_mm: tuple[float, ...], mu: float, noise: float = 0.01, ei: tuple[float, ...] | None = None
) -> tuple[np.ndarray, ...]:
    """The reference's first cycle (16 segments) of an even row of stems of these lengths (the front one
    first; EI relative to the front stem's, default all equal), from 20 mm before it, every 0.5 mm,
    noisy: (x mm, Fx N, first slip x mm, the stems' vertical force on the bar Fy N, noisy alike)."""
    from stemflex.solver.hifi_row import UnevenRow, run_row
    from stemflex.solver.hifi_row.simulate import stem_weights_hat

    length = np.asarray(lengths_mm)
    l0, t = float(length[0]), length.size
    row = UnevenRow(np.arange(t) * S_MM / l0, length / l0, np.ones(t) if ei is None else np.asarray(ei))
    w, q = stem_weights_hat(HEAD_G, STEM_G, length, l0, EI)
    tr = run_row(H_MM / l0, S_MM / l0, t, segments=16, max_step=4.0 / l0, first_only=True, row=row,
                 head=w, stem_weight=q, bar_friction=mu)  # fmt: skip
    xs, fs, slip = np.asarray(tr.xb) * l0, np.asarray(tr.fx) * EI / l0**2, float(tr.slip_xb[0]) * l0
    gs = np.asarray(tr.fy) * EI / l0**2
    x = np.arange(-20.0, slip, 0.5)
    f = np.interp(x, np.concatenate([[-20.0], xs]), np.concatenate([[0.0], fs]))
    g = np.interp(x, np.concatenate([[-20.0], xs]), np.concatenate([[0.0], gs]))
    rng, sd = np.random.default_rng(3), noise * float(fs.max())
    return x, f + sd * rng.standard_normal(x.size), np.array(slip), g + sd * rng.standard_normal(x.size)


def test_a_front_stem_longer_than_the_stems_it_pushes_is_fitted_with_them_at_the_rest_of_the_mean() -> None:
    # a front stem 7 % longer than the two it pushes (the field's length CV is 3-8 %): the cycle's
    # shape is the front stem's against shorter stems ahead; modelled as a row of its own length all
    # through (ahead_at_mean=False) the fit reads mu 0.07 low, with the stems ahead at the declared
    # mean's rest it is within the lone stem's tolerance (MU_TOL, the module's docstring)
    lengths = (856.0, 800.0, 800.0)
    x, f, slip, _ = _uneven_first_cycle(lengths, 0.25)
    row = DeclaredRow(float(np.mean(lengths)), H_MM, S_MM, 3)
    kw = dict(slip_x_mm=float(slip), ei_guess_n_mm2=EI, loads=StemLoads(HEAD_G, STEM_G))
    fit = fit_friction(x, f, row, **kw)  # type: ignore[arg-type]
    assert not fit.error and not fit.edge
    assert abs(fit.mu - 0.25) <= MU_TOL
    assert abs(fit.front_length_mm / lengths[0] - 1.0) <= 0.01  # read from its travel to the slip
    even = fit_friction(x, f, row, ahead_at_mean=False, **kw)  # type: ignore[arg-type]
    assert abs(even.mu - 0.25) > 2 * MU_TOL


def test_the_bars_vertical_force_tells_the_friction_where_the_stems_ahead_are_not_the_declared_ones() -> None:
    # the two stems ahead 40 % stiffer than the front stem, which no declared row says (the field's
    # per-stem EI CV is 10-35 %): Fx's shape alone reads mu high, as the stiffer chain makes the
    # cycle's maximum late; the vertical force on the bar is the force normal to the stem turned by
    # the friction angle (Fy / Fx = tan(theta - atan mu)), which the stems ahead hardly move
    x, f, slip, g = _uneven_first_cycle((800.0, 800.0, 800.0), 0.15, ei=(1.0, 1.4, 1.4))
    row = DeclaredRow(L_MM, H_MM, S_MM, 3)
    kw = dict(slip_x_mm=float(slip), ei_guess_n_mm2=EI, loads=StemLoads(HEAD_G, STEM_G))
    alone = fit_friction(x, f, row, **kw)  # type: ignore[arg-type]
    both = fit_friction(x, f, row, fy_n=g, **kw)  # type: ignore[arg-type]
    assert not both.error and not both.edge
    assert abs(both.mu - 0.15) <= MU_TOL_VERTICAL
    assert abs(both.mu - 0.15) < abs(alone.mu - 0.15)
    assert both.mu_se < alone.mu_se  # twice the samples, and Fy's shape steeper in mu
    # a vertical force that is not the trace's: refused with both lengths, no fit
    short = fit_friction(x, f, row, fy_n=g[:-1], **kw)  # type: ignore[arg-type]
    assert "fy_n" in short.error and str(g.size - 1) in short.error and math.isnan(short.mu)


def test_a_lone_stems_friction_from_both_forces_is_the_references() -> None:
    x, f, slip, g = _uneven_first_cycle((L_MM,), 0.25)
    kw = dict(slip_x_mm=float(slip), ei_guess_n_mm2=EI, loads=StemLoads(HEAD_G, STEM_G))
    both = fit_friction(x, f, LONE_ROW, fy_n=g, **kw)  # type: ignore[arg-type]
    assert not both.error and not both.edge
    assert abs(both.mu - 0.25) <= MU_TOL_VERTICAL
    assert abs(both.front_length_mm / L_MM - 1.0) <= 0.01
    # samples where the vertical axis gave nothing (NaN) are left out of both channels, not fitted as 0
    holes = g.copy()
    holes[::7] = np.nan
    with_holes = fit_friction(x, f, LONE_ROW, fy_n=holes, **kw)  # type: ignore[arg-type]
    assert not with_holes.error and abs(with_holes.mu - 0.25) <= MU_TOL_VERTICAL


def _plot(x: np.ndarray, f: np.ndarray, t: np.ndarray, stems: int, loads: StemLoads) -> FinishedPlot:
    g = PlotGeometry(L_MM, H_MM, S_MM, stems)
    return FinishedPlot("F1", g, {}, 0, 0, 1, 1, "ended", t, f, t, x, loads=loads)


def _settings(model: str, fit: bool = True) -> ProcessingSettings:
    plots = PlotSettings(length_mm=L_MM, height_mm=H_MM, spacing_mm=S_MM, bar_friction=0.15,
                         bar_friction_fit=fit)  # fmt: skip
    return ProcessingSettings(plots=plots, solver=SolverSettings(model=model, estimator="peaks"))


def test_the_pipeline_fits_the_friction_and_writes_it_to_the_csv(lone) -> None:
    x, f, t, _, _ = lone
    r = compute_plot_result(_plot(x, f, t, 1, StemLoads(HEAD_G, STEM_G, 0.15)), _settings("hifi"))
    assert FRICTION_UNRESOLVED not in r.flags, r.flags
    assert abs(r.bar_friction_fitted - 0.25) <= MU_TOL
    assert abs(r.ei_n_mm2 / EI - 1.0) <= EI_TOL
    row = csv_row(r.row("x.mcap"))
    assert "bar_friction_fitted" in COLUMNS and "bar_friction_se" in COLUMNS
    assert abs(float(row["bar_friction_fitted"]) - 0.25) <= MU_TOL
    assert 0 < float(row["bar_friction_se"]) < 0.05
    assert row["bar_friction"] == "0.150"  # the declared fallback, as given


def test_a_model_that_cannot_fit_keeps_the_declared_friction_and_says_so(lone) -> None:
    x, f, t, _, _ = lone
    plot = _plot(x, f, t, 1, StemLoads(HEAD_G, STEM_G, 0.15))
    r = compute_plot_result(plot, _settings("prbm"))
    assert FRICTION_UNRESOLVED in r.flags and FRICTION_UNRESOLVED in PLOT_FLAGS
    plain = compute_plot_result(plot, _settings("prbm", fit=False))
    assert r.ei_n_mm2 == plain.ei_n_mm2  # the declared friction's EI, unchanged
    row = csv_row(r.row("x.mcap"))
    assert row["bar_friction_fitted"] == "" and row["bar_friction_se"] == ""
    assert FRICTION_UNRESOLVED not in plain.flags


def test_the_setting_is_validated() -> None:
    assert PlotSettings().bar_friction_fit is False
    assert PlotSettings(bar_friction_fit=True).bar_friction_fit is True
    for bad in ("maybe", 1, 0.5, "yes"):
        with pytest.raises(ValidationError, match="bar_friction_fit"):
            PlotSettings(bar_friction_fit=bad)


def test_the_setting_through_a_replays_set_and_a_plots_override() -> None:
    from stemflex.config.bounds import check_override
    from stemflex.daemon.replay.reprocess import (
        ReplaySettingsError,
        SettingsChange,
        parse_overrides,
        replay_settings,
    )

    on = replay_settings(None, SettingsChange(sets=("plots.bar_friction_fit=true",)))
    assert on.plots.bar_friction_fit is True
    with pytest.raises(ReplaySettingsError, match=r"plots\.bar_friction_fit"):
        replay_settings(None, SettingsChange(sets=("plots.bar_friction_fit=maybe",)))
    assert parse_overrides(["A1:bar_friction_fit=0"]) == [("A1", "bar_friction_fit", 0)]
    with pytest.raises(ReplaySettingsError, match="bar_friction_fit must be 1"):
        parse_overrides(["A1:bar_friction_fit=2"])
    with pytest.raises(ValueError, match=r"plan\.bar_friction_fit must be 1"):
        check_override("bar_friction_fit", 0.5, "plan")


def test_a_plots_own_setting_wins_over_the_settings(lone) -> None:
    import dataclasses

    x, f, t, _, _ = lone
    plot = dataclasses.replace(_plot(x, f, t, 1, StemLoads(HEAD_G, STEM_G, 0.15)), friction_fit=False)
    r = compute_plot_result(plot, _settings("prbm"))  # settings: fit; the plot: not
    assert FRICTION_UNRESOLVED not in r.flags and math.isnan(r.bar_friction_fitted)
    assert plot.fits_friction(True) is False
    assert dataclasses.replace(plot, friction_fit=None).fits_friction(True) is True


def test_the_fits_runs_honour_the_live_time_bound() -> None:
    from stemflex.solver.friction_fit import first_cycle
    from stemflex.solver.loads_exact import PENDING_MARK, CorrectionPending, time_bound

    with time_bound(0.0), pytest.raises(CorrectionPending, match=PENDING_MARK):
        first_cycle(0.61, 1.0, 1, 0.123, 0.0, 0.3)  # a cycle no test has kept: no run may start
    with time_bound(None):
        kept = first_cycle(0.61, 1.0, 1, 0.123, 0.0, 0.3)
    with time_bound(0.0):
        assert first_cycle(0.61, 1.0, 1, 0.123, 0.0, 0.3) is kept  # kept ones answer within any bound
