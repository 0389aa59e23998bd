"""A dense wheat-like row read as what it is: no shape flag on a row the reference drew as declared.

The reference (`stemflex simulate`: 5 stems, l 800 mm, h 600 mm (0.75 l), s 12 mm (s/l 0.015), EI
40,000 N*mm^2, 10 segments, bar steps of 2 mm) draws the row weightless and with a 2.5 g head, 1 g of
stem and bar friction 0.15. In such a row every stem's force falls before it slips: the first stem's
maximum comes 144 mm before its slip, and each later stem's largest force is at the start of its
cycle (the previous stem's slip), below the first-cycle peak of the stems from it on. The pattern
the flags compare the stems with was those first-cycle peaks (1, 0.80, 0.60, 0.40, 0.20 here against
the reference's 1, 0.65, 0.48, 0.32, 0.16), and the spacing was read between the maxima (62 mm for
s 12): every such plot was flagged `peak_pattern_mismatch` and, with heads, `spacing_mismatch`.

Shown: exact mode's pattern (`trace_fit.cycle_maxima` of the table's whole-row curve) is the
weightless reference's own stems' maxima within 0.01 (the table's interpolation between its nodes;
measured 0.004); the loaded row, as SOCEM lines with 0.5 mN of noise through the pipeline with its
masses and friction declared, has no flag, its spacing read within 0.3 mm of the slips' 11.26 mm
steps, and EI within 2 % (the issue's target with masses and friction declared).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from socem_device import Device, feed
from stemflex.config.processing import ProcessingSettings
from stemflex.config.sources import CalibrationSettings, socem_settings
from stemflex.daemon.cli import main as cli_main
from stemflex.daemon.log.control_events import ControlEvent
from stemflex.daemon.pipeline.core import Pipeline
from stemflex.daemon.results.memory_sink import MemorySink
from stemflex.drivers.chain import SignalChain
from stemflex.solver.trace_fit import cycle_maxima, hifi_unit_curve

EI = 40_000.0
L, H, S, T = 800.0, 600.0, 12.0, 5
LOADS = {"head_mass_g": 2.5, "stem_mass_g": 1.0, "bar_friction": 0.15}
SPEED_MM_S, RATE_HZ = 200.0, 400.0


def _simulate(tmp: Path, capsys: pytest.CaptureFixture[str], loaded: bool) -> tuple[dict, Path]:
    out = tmp / f"row-{loaded}.csv"
    args = ["simulate", "--length", str(L), "--height", str(H), "--spacing", str(S), "--beams", str(T),
            "--ei", str(EI), "--segments", "10", "--step", "2", "--json", "-o", str(out)]  # fmt: skip
    if loaded:
        args += ["--head-mass-g", "2.5", "--stem-mass-g", "1", "--bar-friction", "0.15"]
    capsys.readouterr()
    assert cli_main(args) == 0
    return dict(json.loads(capsys.readouterr().out)), out


def _row(trace: Path) -> dict[str, str]:
    rows = list(csv.DictReader(trace.open()))
    x = np.array([float(r["x_mm"]) for r in rows])
    fx = np.array([float(r["fx_n"]) for r in rows])
    x, fx = np.append(x, x[-1] + np.arange(1.0, 101.0)), np.append(fx, np.zeros(100))  # 100 mm past
    t = x / SPEED_MM_S
    travel = np.interp(np.arange(0.0, t[-1], 1.0 / RATE_HZ), t, x)
    device = Device(seed=1)
    stand, moving = device.still(1.0), device.records(travel, np.interp(travel, x, fx))
    sink = MemorySink(keep_samples=False)
    processing = ProcessingSettings.model_validate({"solver": {"model": "hifi", "estimator": "peaks"}})
    chain = SignalChain([socem_settings("/dev/null")], CalibrationSettings())
    pipeline = Pipeline(processing, sink, chain=chain)
    feed(pipeline, stand, False)
    start = {"length_mm": L, "height_mm": H, "spacing_mm": S, "beams": T, **LOADS}
    at = stand[-1].host_mono_ns + 1, stand[-1].host_wall_ns + 1
    pipeline.on_control(ControlEvent.plot_start("W", *at, start))
    feed(pipeline, moving, False)
    pipeline.on_control(ControlEvent.plot_end(moving[-1].host_mono_ns + 1, moving[-1].host_wall_ns + 1))
    return sink.rows[-1]


def test_a_dense_wheat_row_has_no_shape_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bare, _ = _simulate(tmp_path, capsys, loaded=False)
    reference = np.array(bare["fx_peaks"]) / bare["fx_peaks"][0]
    curve = hifi_unit_curve(H / L, S / L, T)
    assert not isinstance(curve, str), curve
    pattern = cycle_maxima(curve) / cycle_maxima(curve)[0]
    assert np.max(np.abs(pattern - reference)) < 0.01, (pattern, reference)

    loaded, trace = _simulate(tmp_path, capsys, loaded=True)
    assert loaded["fx_peak_x_mm"][0] < loaded["slip_x_mm"][0] - 100.0  # the maximum long before the slip
    row = _row(trace)
    assert row["flags"] == "", row
    slips = float(np.median(np.diff(loaded["slip_x_mm"])))
    assert abs(float(row["spacing_estimated_mm"]) - slips) < 0.3, (row, slips)  # the 0.254 mm print
    assert abs(float(row["ei_n_mm2"]) / EI - 1.0) < 0.02, row
