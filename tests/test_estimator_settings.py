"""The settings of the model, the estimator and the bar radius, as the daemon and `replay --set` read
them, and the plots.csv columns they add (an older file is widened, never refused)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError
from stemflex.config.processing import PlotSettings, ProcessingSettings, SolverSettings
from stemflex.config.settings import load_settings
from stemflex.daemon.pipeline.plot_result import compute_plot_result
from stemflex.daemon.pipeline.tracker import FinishedPlot, PlotGeometry
from stemflex.daemon.results.plots_csv import COLUMNS, FIRST_COLUMNS, PlotsCsv, read_rows
from stemflex.solver.curve import force_curve


def _plot(height_mm: float) -> FinishedPlot:
    curve = force_curve(180.0, height_mm, 25.0, 8, 2.0e5)
    x = np.arange(0.0, curve.x_mm[-1] + 10.0, 0.2)
    fx = curve.value_at(x) + np.random.default_rng(1).normal(0.0, 0.02, x.size)
    t = np.arange(x.size) / 1000.0
    geometry = PlotGeometry(180.0, height_mm, 25.0, 8)
    return FinishedPlot("A1", geometry, {}, 0, 0, 10**9, 10**9, "command", t, fx, t, x)


def test_defaults_and_command_line_values(tmp_path: Path) -> None:
    s = SolverSettings()
    assert (s.model, s.estimator, s.peak_value) == ("auto", "auto", "model")
    assert PlotSettings().bar_radius_mm == 0.0
    settings, _ = load_settings(tmp_path / "absent.toml", {"solver": {"estimator": "trace", "model": "prbm"}},
                                required=False)  # fmt: skip
    assert (settings.solver.estimator, settings.solver.model) == ("trace", "prbm")
    with pytest.raises(ValidationError, match="bar_radius_mm"):
        PlotSettings(bar_radius_mm=-1.0)
    with pytest.raises(ValidationError, match="estimator"):
        SolverSettings(estimator="fit")  # type: ignore[arg-type]


def test_auto_is_exact_mode_inside_its_table_and_the_closed_form_outside() -> None:
    inside = compute_plot_result(_plot(150.0), ProcessingSettings())  # h/l 0.83
    outside = compute_plot_result(_plot(175.0), ProcessingSettings())  # h/l 0.972: beyond 0.95
    # exact mode with its whole-trace fit inside the table; outside, the closed form's first m peaks
    assert (inside.model, inside.estimator, inside.quantity) == ("hifi", "trace", "max")
    assert (outside.model, outside.estimator, outside.quantity) == ("prbm", "peaks", "release")
    assert inside.row("x.mcap").estimator == "trace" and inside.fit_residual is not None
    assert np.isfinite(inside.ei_n_mm2) and np.isfinite(outside.ei_n_mm2)
    # the closed form's own trace solved by the closed form gives its EI back (within the noise)
    assert abs(outside.ei_n_mm2 / 2.0e5 - 1) < 0.01


def test_each_model_is_fed_its_value_and_both_are_kept() -> None:
    plot = _plot(150.0)
    peaks = SolverSettings(model="hifi", estimator="peaks")
    hifi = compute_plot_result(plot, ProcessingSettings(solver=peaks))
    prbm = compute_plot_result(plot, ProcessingSettings(solver=SolverSettings(model="prbm")))
    forced = compute_plot_result(
        plot, ProcessingSettings(solver=SolverSettings(model="prbm", peak_value="max"))
    )
    assert hifi.fx_peak_n == pytest.approx(np.mean(hifi.peaks.max_fx_n[: hifi.used]), rel=1e-12)
    assert prbm.fx_peak_n == pytest.approx(np.mean(prbm.peaks.release_fx_n[: prbm.used]), rel=1e-12)
    assert forced.fx_peak_n == pytest.approx(np.mean(forced.peaks.max_fx_n[: forced.used]), rel=1e-12)
    message = hifi.peaks_message()
    assert message.quantity == "max" and message.fx_n == message.max_fx_n
    assert len(message.release_fx_n) == len(message.max_fx_n) == 8
    row = hifi.row("x.mcap")
    assert (row.estimator, row.fit_residual) == ("peaks", None)


def test_an_older_plots_csv_is_widened_with_the_new_columns(tmp_path: Path) -> None:
    path = tmp_path / "plots.csv"
    old = (
        ",".join(FIRST_COLUMNS)
        + ",rep\n"
        + ",".join(["A0", "t0", *[""] * (len(FIRST_COLUMNS) - 2), "1"])
        + "\n"
    )
    path.write_text(old)
    plots = PlotsCsv(path)
    closed_form = ProcessingSettings(solver=SolverSettings(model="prbm"))
    assert plots.append(compute_plot_result(_plot(165.0), closed_form).row("x.mcap"))
    with open(path, newline="") as f:
        header = next(csv.reader(f))
    assert set(COLUMNS) <= set(header) and header[: len(FIRST_COLUMNS)] == list(FIRST_COLUMNS)
    rows = read_rows(path)
    assert rows[0]["plot_id"] == "A0" and rows[0]["rep"] == "1" and rows[0]["estimator"] == ""
    assert rows[1]["estimator"] == "peaks" and rows[1]["model"] == "prbm"


def test_the_trace_estimator_reports_its_fit() -> None:
    plot = _plot(165.0)
    result = compute_plot_result(
        plot, ProcessingSettings(solver=SolverSettings(model="prbm", estimator="trace"))
    )
    assert result.estimator == "trace" and result.row("x.mcap").estimator == "trace"
    # the closed form's own trace: the closed form's fit explains it
    assert abs(result.ei_n_mm2 / 2.0e5 - 1) < 0.01 and 0 <= result.fit_residual < 0.05
    assert "trace_unexplained" not in result.flags
    assert len(result.peaks) == 8  # the stems are read whatever the estimator
