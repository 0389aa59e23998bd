"""solver.pchip against scipy's PchipInterpolator: the same values bit for bit (the exact table's
results must not move by replacing it), on random grids with flat runs, sign changes and end cases."""

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator as Scipy
from stemflex.solver.pchip import PchipInterpolator


@pytest.mark.parametrize("n", [2, 3, 4, 9, 31])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_values_and_coefficients_equal_scipys_exactly(n: int, axis: int) -> None:
    rng = np.random.default_rng(n * 10 + axis)
    x = np.cumsum(rng.uniform(0.01, 2.0, n)) - 3.0
    shape = [5, 6, 7]
    shape[axis] = n
    y = np.round(rng.normal(size=shape) * 2) / 2  # repeated neighbours (zero slopes), sign changes
    ours, ref = PchipInterpolator(x, y, axis=axis), Scipy(x, y, axis=axis)
    assert np.array_equal(ours.c, ref.c)
    pts = np.concatenate([rng.uniform(x[0] - 1, x[-1] + 1, 299 - n), x, [np.nan]]).reshape(3, -1)
    a, b = ours(pts), ref(pts)
    assert a.shape == b.shape
    assert np.array_equal(a, b, equal_nan=True)


def test_monotone_data_stays_monotone_between_nodes() -> None:
    x = np.array([0.0, 1.0, 1.5, 4.0, 4.2])
    y = np.array([0.0, 0.1, 3.0, 3.0, 5.0])  # a flat step: PCHIP must not overshoot it
    v = PchipInterpolator(x, y)(np.linspace(0, 4.2, 2001))
    assert (np.diff(v) >= 0).all()
    assert v.max() == 5.0 and v.min() == 0.0
