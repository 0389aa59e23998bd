"""Exact mode: the shipped table of reference peaks, its inversion and its guard rails."""

import json
import subprocess
import sys

import numpy as np
import pytest
from stemflex.solver import exact_table
from stemflex.solver.flags import Flag, flag_names
from stemflex.solver.hifi_row import run_row
from stemflex.solver.models import MODELS, solve


def test_hifi_is_registered_and_round_trips() -> None:
    assert MODELS["hifi"] is exact_table.solve
    geo = {"length_mm": 180.0, "height_mm": 150.0, "spacing_mm": [10.0, 25.0], "beams": 8}
    fwd = solve("hifi", **geo, ei_nmm2=63000.0)
    assert np.all(fwd.ok)
    back = solve("hifi", **geo, fx_peak_n=fwd.fx_peak_n)
    np.testing.assert_allclose(back.ei_nmm2, 63000.0, rtol=1e-12)
    via_f = solve("hifi", **geo, f_peak_n=fwd.f_peak_n)
    np.testing.assert_allclose(via_f.ei_nmm2, 63000.0, rtol=1e-12)
    assert np.all(fwd.f_peak_n > fwd.fx_peak_n)  # the bar force has an upward component
    assert list(fwd.m) == list(9 - fwd.u)


def test_peak_scales_with_ei_over_l_squared() -> None:
    a = solve("hifi", length_mm=180.0, height_mm=144.0, spacing_mm=18.0, beams=8, ei_nmm2=63000.0)
    b = solve("hifi", length_mm=90.0, height_mm=72.0, spacing_mm=9.0, beams=8, ei_nmm2=2 * 63000.0)
    np.testing.assert_allclose(b.fx_peak_n, 8.0 * a.fx_peak_n, rtol=1e-12)


@pytest.mark.parametrize(("h", "s"), [(0.81, 0.07), (0.73, 0.19)])
def test_table_matches_direct_reference_runs_off_the_grid(h: float, s: float) -> None:
    table = exact_table.shipped_table()
    assert not np.isclose(table.height_ratios, h).any() and not np.isclose(table.spacing_ratios, s).any()
    direct = run_row(h, s, table.stems, segments=table.segments, first_only=True).peak_fx[0]
    res = solve("hifi", length_mm=1.0, height_mm=h, spacing_mm=s, beams=table.stems, fx_peak_n=direct)
    # EI within 1 % of the reference model (the exact-mode target)
    assert res.ei_nmm2[0] == pytest.approx(1.0, rel=1e-2)


def test_outside_the_table_is_flagged_never_extrapolated() -> None:
    res = solve(
        "hifi",
        length_mm=180.0,
        height_mm=[175.0, 150.0, 150.0, 150.0],
        spacing_mm=[20.0, 20.0, 1.0, 20.0],
        beams=[8, 8, 8, 1],
        fx_peak_n=5.0,
        errors="mark",
    )
    outside = Flag.OUTSIDE_HIFI_TABLE
    assert [bool(f & outside) for f in res.flags] == [True, False, True, True]
    assert np.isnan(res.ei_nmm2[[0, 2, 3]]).all() and np.isfinite(res.ei_nmm2[1])
    assert "h/l" in res.error[0] and "s/l" in res.error[2] and "1 stems" in res.error[3]
    assert flag_names(int(res.flags[0])) == ["outside_hifi_table"]
    with pytest.raises(ValueError, match="outside the hifi table"):
        solve("hifi", length_mm=180.0, height_mm=175.0, spacing_mm=20.0, beams=8, fx_peak_n=5.0)


def test_solve_cli_with_model_hifi() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "stemflex.daemon.cli", "solve", "--length", "180", "--height", "150",
         "--spacing", "20", "--beams", "8", "--fx", "6", "--model", "hifi", "--json"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    row = out if isinstance(out, dict) else out[0]
    expected = solve("hifi", length_mm=180.0, height_mm=150.0, spacing_mm=20.0, beams=8, fx_peak_n=6.0)
    assert row["ei"] == pytest.approx(float(expected.ei_nmm2[0]), rel=1e-9)


def test_vectorized_pchip_equals_scipy_regular_grid_pchip() -> None:
    # the table's fast path must give RegularGridInterpolator(method="pchip")'s values (same sequence
    # of 1-D PCHIPs), nodes included
    table = exact_table.shipped_table()
    rng = np.random.default_rng(3)
    h = np.concatenate([rng.uniform(0.5, 0.88, 40), table.height_ratios[[0, 7, -1]]])
    s = np.concatenate([rng.uniform(table.spacing_ratios[0], table.spacing_ratios[-1], 40),
                        table.spacing_ratios[[0, 11, -1]]])  # fmt: skip
    fast = table._log_peaks(h, np.log(s))
    ifx, if_ = table._interp
    pts = np.column_stack([h, np.log(s)])
    np.testing.assert_allclose(fast[0], ifx(pts), rtol=0, atol=1e-13)
    np.testing.assert_allclose(fast[1], if_(pts), rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.exp(fast[0][-3:]), table.fx_peak_hat[[0, 7, -1], [0, 11, -1]], rtol=1e-13)
