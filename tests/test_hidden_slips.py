"""Exact mode's step at each slip (what `slips_hidden` compares with the reader's threshold) against
the reference's own drops.

The reference (`stemflex simulate`, weightless, 3 stems, l 800 mm, h 600 mm, s 15 mm, EI 40,000
N*mm^2) draws the row; a slip is two points of its trace 1 um apart, the force before and after. The
table's whole-row curve of that geometry, scaled by EI / l^2, must give the same drops (the table is
built from the same reference at other meshes: within 0.5 %), and a slip counts as hidden exactly
when its drop is below twice the threshold.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
from stemflex.daemon.cli import main as cli_main
from stemflex.daemon.pipeline.hidden_slips import HIDDEN_FACTOR, hidden_count, slip_steps
from stemflex.solver.trace_fit import cycle_maxima, hifi_unit_curve

L_MM, H_MM, S_MM, EI = 800.0, 600.0, 15.0, 40_000.0


def _reference_drops(tmp_path: Path) -> tuple[np.ndarray, float]:
    out = tmp_path / "row.csv"
    args = ["simulate", "--length", "800", "--height", "600", "--spacing", "15", "--beams", "3",
            "--ei", str(EI), "--step", "8", "--json", "-o", str(out)]  # fmt: skip
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        assert cli_main(args) == 0
    first_peak = float(json.loads(text.getvalue())["fx_peaks"][0])
    data = np.genfromtxt(out, delimiter=",", names=True)
    x, f = data["x_mm"], data["fx_n"]
    at = np.flatnonzero((np.diff(x) < 1e-5) & (f[:-1] > 0))  # the points 1 um apart, loaded before
    return f[at] - f[at + 1], first_peak


def test_the_tables_steps_are_the_references_drops(tmp_path: Path) -> None:
    drops, first_peak = _reference_drops(tmp_path)
    curve = hifi_unit_curve(H_MM / L_MM, S_MM / L_MM, 3, 0.0)
    assert not isinstance(curve, str)
    steps = slip_steps(curve) * EI / L_MM**2
    assert drops.size == 3
    assert np.allclose(steps, drops, rtol=0.005), (steps, drops)
    # scaled by the first maximum read instead of by EI (what the daemon knows): the same steps
    scale = first_peak / float(cycle_maxima(curve)[0])
    assert np.allclose(slip_steps(curve) * scale, drops, rtol=0.005)
    # hidden: below HIDDEN_FACTOR thresholds, counted at thresholds between the drops
    low, mid, high = np.sort(drops)
    assert hidden_count(curve, first_peak, 0.99 * low / HIDDEN_FACTOR) == 0
    assert hidden_count(curve, first_peak, 1.01 * low / HIDDEN_FACTOR) == 1
    assert hidden_count(curve, first_peak, 1.01 * mid / HIDDEN_FACTOR) == 2
    assert hidden_count(curve, first_peak, 1.01 * high / HIDDEN_FACTOR) == 3
