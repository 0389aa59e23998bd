"""The exact elastica (docs/facts.md §2) and the discrete stem of the reference model against it."""

import numpy as np
import pytest
from scipy.optimize import root
from stemflex.solver.elastica import bar_contact_state, end_loaded_tip, load_for_tip_angle, lone_stem_peak
from stemflex.solver.hifi_beam import bending_matrix, node_positions

# Bisshopp and Drucker (1945), P L^2 / EI = 1, force perpendicular to the undeflected axis
BD_TIP_ANGLE_DEG = 26.4335
BD_DEFLECTION = 0.301721
BD_SHORTENING = 0.056433


def test_elliptic_solution_matches_bisshopp_drucker() -> None:
    tip = end_loaded_tip(1.0, 1.0, 1.0)
    # the published values have 6 significant digits
    assert np.degrees(tip.theta_tip_rad) == pytest.approx(BD_TIP_ANGLE_DEG, rel=2e-6)
    assert tip.x_tip_mm == pytest.approx(BD_DEFLECTION, rel=2e-6)
    assert 1.0 - tip.y_tip_mm == pytest.approx(BD_SHORTENING, rel=2e-5)


def test_elastica_scales_with_length_and_ei() -> None:
    # P L^2 / EI = 1 again with L = 180 mm, EI = 63000 N mm^2
    tip = end_loaded_tip(63000.0 / 180.0**2, 180.0, 63000.0)
    assert tip.x_tip_mm == pytest.approx(BD_DEFLECTION * 180.0, rel=2e-6)
    load = load_for_tip_angle(tip.theta_tip_rad, 180.0, 63000.0)
    assert load == pytest.approx(63000.0 / 180.0**2, rel=1e-10)


def _discrete_dead_load(n: int) -> tuple[float, float, float]:
    k = bending_matrix(n)
    sol = root(lambda th: k @ th - np.cos(th) / n, np.zeros(n), tol=1e-14)
    x, y = node_positions(sol.x, 0.0)
    return float(np.degrees(sol.x[-1])), float(x[-1]), float(1.0 - y[-1])


def test_discrete_stem_converges_to_bisshopp_drucker_at_production_mesh() -> None:
    angle, defl, short = _discrete_dead_load(32)
    assert angle == pytest.approx(BD_TIP_ANGLE_DEG, rel=1e-3)
    assert defl == pytest.approx(BD_DEFLECTION, rel=1e-3)
    assert short == pytest.approx(BD_SHORTENING, rel=1e-3)


def test_discrete_stem_is_second_order() -> None:
    errs = [abs(_discrete_dead_load(n)[1] / BD_DEFLECTION - 1.0) for n in (16, 32)]
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.05)


def test_bar_path_ends_at_slip_with_tip_at_bar_height() -> None:
    x, fx, fy = bar_contact_state(1.0, 0.8, 1.0)
    # tip at (x, h): chord <= length, force normal to the tip (Fy / Fx = tan theta_o > 0)
    assert np.hypot(x, 0.8) < 1.0
    assert fx > 0 and fy > 0


@pytest.mark.parametrize("h", [0.5, 0.8])
def test_lone_stem_peak_is_before_the_slip(h: float) -> None:
    peak, x_peak = lone_stem_peak(1.0, h, 1.0)
    x_slip, fx_slip, _ = bar_contact_state(1.0, h, 1.0)
    assert peak > fx_slip and x_peak < x_slip
