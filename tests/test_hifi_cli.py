"""`stemflex simulate` as a real subprocess: CSV trace and JSON peaks of the reference model."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from stemflex.solver.hifi_row import simulate_row

ARGS = ["--length", "180", "--height", "150", "--spacing", "30", "--beams", "3", "--ei", "63000"]


def _stemflex(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "stemflex.daemon.cli", *argv], capture_output=True, text=True, timeout=120
    )


def test_simulate_writes_trace_and_prints_peaks(tmp_path: Path) -> None:
    out = tmp_path / "trace.csv"
    proc = _stemflex("simulate", *ARGS, "--segments", "16", "-o", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["x_mm", "fx_n", "fy_n"]
    fx = np.array([float(r["fx_n"]) for r in rows])
    x = np.array([float(r["x_mm"]) for r in rows])
    assert len(summary["fx_peaks"]) == 3 and len(summary["fx_peak_x_mm"]) == 3
    # the trace holds each peak at its position, and nothing above the largest peak
    for peak, xp in zip(summary["fx_peaks"], summary["fx_peak_x_mm"], strict=True):
        i = int(np.argmin(np.abs(x - xp)))
        assert fx[i] == pytest.approx(peak, rel=1e-6)
    assert fx.max() == pytest.approx(max(summary["fx_peaks"]), rel=1e-6)
    assert np.all(np.diff(x) >= 0)
    # same numbers as the library call
    sim = simulate_row(180.0, 150.0, 30.0, 3, 63000.0, segments=16)
    np.testing.assert_allclose(summary["fx_peaks"], sim.fx_peaks_n, rtol=1e-8)


@pytest.mark.parametrize(
    "bad",
    [["--height", "200"], ["--bar-radius", "20"], ["--bar-radius", "-1"], ["--spacing", "-1"],
     ["--segments", "2"]],
)
def test_simulate_rejects_bad_input_in_one_line(bad: list[str]) -> None:
    argv = list(ARGS)
    for k in range(0, len(bad), 2):
        if bad[k] in argv:
            argv[argv.index(bad[k]) + 1] = bad[k + 1]
        else:
            argv += bad[k : k + 2]
    proc = _stemflex("simulate", *argv)
    assert proc.returncode == 2
    assert proc.stderr.startswith("stemflex simulate: error:") and proc.stderr.count("\n") == 1


def test_simulate_with_a_round_bar() -> None:
    argv = ["--length", "180", "--height", "126", "--spacing", "900", "--beams", "1", "--ei", "63000",
            "--segments", "16", "--json"]  # fmt: skip
    point = json.loads(_stemflex("simulate", *argv).stdout)
    proc = _stemflex("simulate", *argv, "--bar-radius", "5")
    assert proc.returncode == 0, proc.stderr
    round_bar = json.loads(proc.stdout)
    assert round_bar["bar_radius_mm"] == 5.0 and point["bar_radius_mm"] == 0.0
    sim = simulate_row(180.0, 126.0, 900.0, 1, 63000.0, segments=16, bar_radius_mm=5.0)
    np.testing.assert_allclose(round_bar["fx_peaks"], sim.fx_peaks_n, rtol=1e-8)
    assert round_bar["fx_peaks"][0] > point["fx_peaks"][0]
    assert round_bar["fx_peak_x_mm"][0] < point["fx_peak_x_mm"][0]  # the bar's centre stays R back
