"""A finished plot's result on arrays: what happens without travel, and how the row is formatted."""

from __future__ import annotations

import numpy as np
from stemflex.config.processing import ProcessingSettings, SolverSettings
from stemflex.daemon.pipeline.plot_result import PlotResult, compute_plot_result
from stemflex.daemon.pipeline.tracker import FinishedPlot, PlotGeometry
from stemflex.daemon.results import plots_csv
from stemflex.daemon.results.plots_csv import COLUMNS
from stemflex.solver.curve import force_curve

WALL = 1_780_000_000_000_000_000


def csv_row(result: PlotResult) -> dict[str, str]:
    return plots_csv.csv_row(result.row(""))


def finished(x: np.ndarray | None, fx: np.ndarray, extra: dict[str, str] | None = None) -> FinishedPlot:
    t = np.arange(fx.size) / 400.0
    return FinishedPlot(
        "A1", PlotGeometry(180.0, 160.0, 30.0, None), extra or {}, 0, WALL, 10**9, WALL + 10**9, "command",
        t, fx, t if x is not None else np.empty(0), x if x is not None else np.empty(0),
    )  # fmt: skip


def test_noiseless_model_curve_gives_back_its_ei() -> None:
    curve = force_curve(180.0, 160.0, 30.0, 6, 40000.0)
    x = np.arange(0.0, curve.x_mm[-1] + 10.0, 0.05)
    closed_form = ProcessingSettings(solver=SolverSettings(model="prbm"))  # the model's own curve
    result = compute_plot_result(finished(x, curve.value_at(x)), closed_form)
    assert (result.u, result.m, result.peaks_found) == (curve.u, curve.m, 6)
    # sampled every 0.05 mm: the flank read half a sample past the last is within slope * dx / 2
    assert abs(result.fx_peak_n / curve.fx_peak_n - 1) < 1e-3
    assert abs(result.ei_n_mm2 / 40000.0 - 1) < 1e-3
    assert result.flags == []


def test_without_travel_there_is_no_ei_but_a_row_that_says_why() -> None:
    curve = force_curve(180.0, 160.0, 30.0, 6, 40000.0)
    x = np.arange(0.0, curve.x_mm[-1], 0.25)
    result = compute_plot_result(finished(None, curve.value_at(x)), ProcessingSettings())
    assert {"no_position", "too_few_peaks"} <= set(result.flags)
    assert np.isnan(result.ei_n_mm2) and "no bar travel" in result.error
    row = csv_row(result)
    assert row["ei_n_mm2"] == "" and set(row["flags"].split(";")) == set(result.flags)


def test_row_columns_formats_and_plan_columns() -> None:
    curve = force_curve(180.0, 160.0, 30.0, 6, 40000.0)
    x = np.arange(0.0, curve.x_mm[-1] + 10.0, 0.25)
    plan = {"rep": "2", "ei_n_mm2": "from the plan"}  # a plan column named like a measured one
    row = csv_row(compute_plot_result(finished(x, curve.value_at(x), plan), ProcessingSettings()))
    assert list(row)[: len(COLUMNS)] == list(COLUMNS)
    assert row["rep"] == "2" and row["plan_ei_n_mm2"] == "from the plan"
    assert row["ei_n_mm2"] != "from the plan" and "." in row["ei_n_mm2"]
    assert row["start_time"] == "2026-05-28T20:26:40.000Z" and row["end_time"] == "2026-05-28T20:26:41.000Z"
    assert row["beams"] == "" and row["length_mm"] == "180.00" and row["mcap_file"] == ""
    peaks = row["fx_peaks_n"].split(";")
    assert len(peaks) == 6 and all(len(v.split(".")[1]) == 4 for v in peaks)


def test_a_model_that_cannot_solve_the_plot_says_why_in_the_flags() -> None:
    """Exact mode outside its table (h/l = 0.972 > 0.95): solver_error plus the model's own flag and
    text; the peaks are still in the row."""
    curve = force_curve(180.0, 175.0, 30.0, 8, 40000.0)
    x = np.arange(0.0, curve.x_mm[-1] + 10.0, 0.25)
    plot = finished(x, curve.value_at(x))
    plot.geometry = PlotGeometry(180.0, 175.0, 30.0, 8)
    settings = ProcessingSettings.model_validate({"solver": {"model": "hifi"}})
    result = compute_plot_result(plot, settings)
    assert {"solver_error", "outside_hifi_table"} <= set(result.flags)
    assert "outside the hifi table" in result.error and np.isnan(result.ei_n_mm2)
    assert len(csv_row(result)["fx_peaks_n"].split(";")) == 8
