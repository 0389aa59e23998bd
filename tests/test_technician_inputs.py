"""The operator's inputs checked once for every front end (config.bounds.geometry_problem) and the
stems' masses and the bar's friction carried from a plan or a replay override to the CSV and to the
solver's call. The live daemon's side of the same rules: tests/test_technician.py."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from daemon_harness import CLI
from stemflex.config.bounds import geometry_problem
from stemflex.daemon.log.batches import input_batches
from stemflex.daemon.log.reader import McapScan, read_settings_json
from stemflex.daemon.pipeline.core import Pipeline
from stemflex.daemon.pipeline.plot_result import LOADS_NOT_MODELLED, _takes_loads
from stemflex.daemon.pipeline.tracker import plot_friction_fit
from stemflex.daemon.replay.reprocess import override_event, parse_overrides, replay_settings
from stemflex.daemon.results.memory_sink import MemorySink
from stemflex.daemon.results.plots_csv import read_rows
from stemflex.daemon.service.plot_plan import PlanError, PlotPlan
from stemflex.solver import models
from stemflex.solver.loads import StemLoads

SESSION = Path(__file__).resolve().parent.parent / "replay_data" / "socem_session.mcap"


@pytest.mark.parametrize(
    ("geometry", "message"),
    [
        ((18.0, 16.5, 2.49), "length 18 mm: was it cm?"),  # the plot: all three in cm
        ((180.0, 165.0, 2.49), "spacing 2.49 mm: was it cm?"),
        ((0.18, 0.165, 0.0249), "length 0.18 mm: was it m?"),
        ((1.9, 1.7, 25.0), "length 1.9 mm: was it m?"),  # 19 mm, 48 mm: still no crop's
        ((3.0, 2.5, 25.0), "length 3 mm: was it m or inches?"),
        ((0.01, 0.005, 25.0), "length 0.01 mm: below any crop's"),
        ((5000.0, 100.0, 25.0), "length 5000 mm is above any crop's"),
        ((180.0, 190.0, 25.0), "bar height 190 mm is not below the stem length 180 mm"),
        ((180.0, 180.0, 25.0), "bar height 180 mm is not below the stem length 180 mm"),
    ],
)
def test_geometry_outside_a_crop_names_the_likely_unit(geometry: tuple[float, ...], message: str) -> None:
    assert message in geometry_problem(*geometry)


def test_crop_geometry_passes() -> None:
    for geometry in ((180.0, 165.0, 24.9), (800.0, 640.0, 12.0), (50.0, 40.0, 3.0), (3000.0, 2500.0, 1000.0)):
        assert geometry_problem(*geometry) == ""
    assert geometry_problem(None, 190.0, None) == ""  # l left to the settings: h alone is no error


def test_plan_rows_bring_masses_and_friction_and_refuse_a_length_in_cm() -> None:
    plan = PlotPlan.parse("plot_id,length,head_mass_g,stem_mass_g,bar_friction,rep\n"
                          "A1,800,2.4,1.1,0.2,1\nA2,,0,,,1\n")  # fmt: skip
    assert plan.entries[0].overrides == {"length_mm": 800.0, "head_mass_g": 2.4, "stem_mass_g": 1.1,
                                         "bar_friction": 0.2}  # fmt: skip
    assert plan.entries[1].overrides == {"head_mass_g": 0.0} and plan.extra_columns == ["rep"]
    with pytest.raises(PlanError, match=r"plan.csv:3: plot B2: length 18 mm: was it cm\?"):
        PlotPlan.parse("plot_id,length,height\nB1,180,160\nB2,18,16\n", "plan.csv")
    with pytest.raises(PlanError, match=r"plan.csv:2: plot B1: bar height 200 mm is not below"):
        PlotPlan.parse("plot_id,length,height\nB1,180,200\n", "plan.csv")
    with pytest.raises(PlanError, match=r"bar_friction must be a finite number in \[0, 2\]"):
        PlotPlan.parse("plot_id,bar_friction\nB1,3\n", "plan.csv")


def test_plan_rows_ask_for_the_friction_fit_per_plot_or_leave_it_to_the_settings() -> None:
    plan = PlotPlan.parse("plot_id,bar_friction,bar_friction_fit\nA1,0.15,1\nA2,0.15,0\nA3,0.15,\n")
    fits = [e.overrides.get("bar_friction_fit") for e in plan.entries]
    assert fits == [1, 0, None] and plan.extra_columns == []  # a switch, not a column carried to the CSV
    assert [plot_friction_fit(e.overrides) for e in plan.entries] == [True, False, None]
    for cell in ("yes", "2"):
        with pytest.raises(PlanError, match=r"plan.csv:2 column bar_friction_fit: .*be 1 \(fit .*\) or 0"):
            PlotPlan.parse(f"plot_id,bar_friction_fit\nB1,{cell}\n", "plan.csv")


def test_replay_overrides_are_held_to_a_crop_as_a_start_is(tmp_path: Path) -> None:
    for item, message in (("T1-R1-P01:length_mm=18", "length 18 mm: was it cm?"),
                          ("spacing_mm=2.5", "spacing 2.5 mm: was it cm?"),
                          ("T1-R1-P01:height_mm=181", "of plot T1-R1-P01: bar height 181 mm is not below")):
        out = tmp_path / "out.csv"
        cmd = [*CLI, "replay", str(SESSION), "--override", item, "-o", str(out), "--no-progress"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert proc.returncode != 0 and message in proc.stderr, (item, proc.stderr)


def test_replay_override_of_a_head_mass_reaches_the_csv_of_that_plot_only(tmp_path: Path) -> None:
    out = tmp_path / "out.csv"
    cmd = [*CLI, "replay", str(SESSION), "--override", "T1-R1-P02:head_mass_g=2.4", "-o", str(out)]
    proc = subprocess.run([*cmd, "--no-progress"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    rows = {r["plot_id"]: r for r in read_rows(out)}
    assert rows["T1-R1-P02"]["head_mass_g"] == "2.400"
    assert [rows[p]["head_mass_g"] for p in ("T1-R1-P01", "T1-R1-P03")] == ["0.000", "0.000"]
    # where the solver does not take the loads yet the plot says so; the others are today's results
    live = {r["plot_id"]: r for r in read_rows(SESSION.with_suffix(".csv"))}
    for pid in ("T1-R1-P01", "T1-R1-P03"):
        assert rows[pid]["ei_n_mm2"] == live[pid]["ei_n_mm2"]


def test_loads_reach_the_solve_call_or_are_flagged() -> None:
    """The pipeline hands a plot's loads to its model where the model takes ``loads=`` (recorded in
    the result as ``solve_loads``) and flags loads_not_modelled where it does not; no loads: the
    call as today, nothing recorded, no flag."""
    settings = replay_settings(read_settings_json(SESSION))
    overrides = parse_overrides(["T1-R1-P03:head_mass_g=2.4", "T1-R1-P03:bar_friction=0.15"])
    sink = MemorySink(keep_samples=False)
    pipeline = Pipeline(settings, sink)
    results = []
    for kind, _t, _source, payload in input_batches(McapScan(SESSION)):
        if kind == "raw":
            pipeline.on_raw_batch(payload)
        elif kind == "control":
            pipeline.on_control(override_event(payload, overrides, settings.processing.plots))
        else:
            pipeline.on_gap(payload)
        if pipeline.last_result is not None and (not results or results[-1] is not pipeline.last_result):
            results.append(pipeline.last_result)
    by_id = {r.plot.plot_id: r for r in results}
    loaded = by_id["T1-R1-P03"]
    assert loaded.plot.loads == StemLoads(head_mass_g=2.4, bar_friction=0.15)
    takes = _takes_loads(models.MODELS[loaded.model])
    assert (loaded.solve_loads == loaded.plot.loads) is takes
    # flagged where the model cannot take them, or takes them without modelling them (the PRBM)
    assert (LOADS_NOT_MODELLED in loaded.flags) is (not takes or loaded.model == "prbm")
    for pid in ("T1-R1-P01", "T1-R1-P02"):
        assert by_id[pid].solve_loads is None and LOADS_NOT_MODELLED not in by_id[pid].flags
    row = {r["plot_id"]: r for r in sink.rows}["T1-R1-P03"]
    assert (row["head_mass_g"], row["stem_mass_g"], row["bar_friction"]) == ("2.400", "0.000", "0.150")
