"""The PRBM coefficient fits against the published values of docs/facts.md §1 (Howell's tables)."""

import numpy as np
import pytest
from stemflex.solver import fits


@pytest.mark.parametrize(
    ("n", "tabulated"), [(0, 1.2385), (1, 1.2467), (2, 1.2511), (3, 1.2534), (5, 1.2557), (10, 1.2578)]
)
def test_c_theta_matches_howells_table_within_0_04_percent(n: float, tabulated: float) -> None:
    assert abs(float(fits.c_theta(n)) / tabulated - 1) < 4e-4


def test_classic_n0_values() -> None:
    # gamma = 0.8517, K_Theta = 2.65, c_theta = 1.24 (rounded as published)
    assert float(fits.gamma(0.0)) == pytest.approx(0.8517, abs=5e-4)
    assert float(fits.k_theta(0.0)) == pytest.approx(2.65, abs=5e-3)
    assert float(fits.c_theta(0.0)) == pytest.approx(1.24, abs=5e-3)


def test_gamma_pieces_and_the_published_discontinuity_at_n_0_5() -> None:
    # docs/facts.md §1: 0.84300 (n = 0.5 from the middle piece) vs 0.83837 (just above, upper piece)
    assert float(fits.gamma(0.5)) == pytest.approx(0.852144 - 0.0182867 * 0.5, abs=1e-12)
    assert float(fits.gamma(0.5)) == pytest.approx(0.84300, abs=1e-5)
    assert float(fits.gamma(0.5 + 1e-12)) == pytest.approx(0.83837, abs=1e-5)
    assert float(fits.gamma(-3.0)) == pytest.approx(0.912364 + 0.0145928 * -3.0, abs=1e-12)


def test_k_theta_pieces_meet_the_published_polynomials() -> None:
    n = -2.0
    mid = 1.967647 - 2.616021 * n - 3.738166 * n**2 - 2.649437 * n**3 - 0.891906 * n**4 - 0.113063 * n**5
    assert float(fits.k_theta(n)) == pytest.approx(mid, abs=1e-12)
    n = -4.0
    assert float(fits.k_theta(n)) == pytest.approx(3.024112 + 0.121290 * n + 0.003169 * n**2, abs=1e-12)


def test_arrays_scalars_and_range() -> None:
    n = np.array([[-2.0, -1.0], [0.0, 12.0]])  # c_theta is fitted down to -1.5 only
    assert fits.gamma(n).shape == (2, 2)
    assert fits.n_in_fit_range(n).tolist() == [[False, True], [True, False]]
    # the slope used by the Newton steps is the derivative of c_theta
    x = np.linspace(0, 10, 11)
    numeric = (fits.c_theta(x + 1e-6) - fits.c_theta(x - 1e-6)) / 2e-6
    assert np.allclose(fits.c_theta_slope(x), numeric, atol=1e-8)
