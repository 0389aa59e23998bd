"""Howell's PRBM fits for an end-loaded cantilever as functions of the load ratio n (docs/facts.md §1).

n = vertical / horizontal force component, positive = compressive; with the force perpendicular to the
beam end, n = tan(theta_o). Each fit is a piecewise polynomial; outside its tabulated range the nearest
piece is evaluated as it is (what the authors' code does) and callers flag it with `n_in_fit_range`.
All functions take and return numpy arrays (or scalars) elementwise.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

# Range over which all three fits are defined (exclusive lower, inclusive upper bound).
N_FIT_MIN = -5.0
N_FIT_MAX = 10.0
# c_theta is only fitted down to n = -1.5.
N_FIT_MIN_C_THETA = -1.5

# Classic n = 0 values, the start of the paper's gamma iteration (Sec. 2.1).
GAMMA_START = 0.8517

_GAMMA_BREAK_HIGH = 0.5
_GAMMA_BREAK_LOW = -1.8316


def _poly(n: NDArray[np.float64], coeffs: tuple[float, ...]) -> NDArray[np.float64]:
    """Horner evaluation of c0 + c1 n + c2 n^2 + ... (coefficients in increasing powers)."""
    out = n * coeffs[-1] + coeffs[-2]
    for c in reversed(coeffs[:-2]):
        out *= n
        out += c
    return np.asarray(out)


_GAMMA_HIGH = (0.841655, -0.0067807, 0.000438)  # 0.5 < n <= 10
_GAMMA_MID = (0.852144, -0.0182867)  # -1.8316 < n <= 0.5
_GAMMA_LOW = (0.912364, 0.0145928)  # -5 < n <= -1.8316

_K_LOW = (3.024112, 0.121290, 0.003169)  # -5 < n <= -2.5
_K_MID = (1.967647, -2.616021, -3.738166, -2.649437, -0.891906, -0.113063)  # -2.5 < n <= -1
_K_HIGH = (2.654855, -0.0509896, 0.0126749, -0.00142039, 0.0000584525)  # -1 < n <= 10

_C_HIGH = (1.238845, 0.009113, -0.001929, 0.000191, -0.000007)  # -0.5 < n <= 10
_C_LOW = (1.238945, 0.012035, 0.00454)  # -1.5 <= n <= -0.5


def _piecewise(
    n: ArrayLike, top: tuple[float, ...], lower: tuple[tuple[float, tuple[float, ...]], ...]
) -> NDArray[np.float64]:
    """Evaluate `top`, then each (bound, coeffs) of `lower` (descending bounds) where n <= bound.

    A lower piece is only evaluated when some n reaches it (one min() instead of a full pass), which
    keeps the common solver case, n >= 0, at one or two polynomials."""
    arr = np.asarray(n, dtype=float)
    out = _poly(arr, top)
    if arr.size == 0:
        return out
    lowest = arr.min()
    for bound, coeffs in lower:
        if not lowest > bound:  # also when NaN is present
            out = np.where(arr <= bound, _poly(arr, coeffs), out)
    return out


def gamma(n: ArrayLike) -> NDArray[np.float64]:
    """Characteristic radius factor gamma(n) (paper Eq. A6)."""
    return _piecewise(n, _GAMMA_HIGH, ((_GAMMA_BREAK_HIGH, _GAMMA_MID), (_GAMMA_BREAK_LOW, _GAMMA_LOW)))


def k_theta(n: ArrayLike) -> NDArray[np.float64]:
    """Stiffness coefficient K_Theta(n) (paper Eq. A9, the three pieces of docs/facts.md §1)."""
    return _piecewise(n, _K_HIGH, ((-1.0, _K_MID), (-2.5, _K_LOW)))


def c_theta(n: ArrayLike) -> NDArray[np.float64]:
    """Parametric angle coefficient c_theta(n): theta_o = c_theta * Theta (paper Eq. A3)."""
    return _piecewise(n, _C_HIGH, ((-0.5, _C_LOW),))


def n_in_fit_range(n: ArrayLike) -> NDArray[np.bool_]:
    """True where all three fits are used inside their fitted range (-1.5 <= n <= 10)."""
    n = np.asarray(n, dtype=float)
    return (n >= N_FIT_MIN_C_THETA) & (n <= N_FIT_MAX)


def c_theta_slope(n: ArrayLike) -> NDArray[np.float64]:
    """d c_theta / dn, for Newton steps on n = tan(c_theta(n) Theta)."""
    high = tuple(k * c for k, c in enumerate(_C_HIGH))[1:]
    low = tuple(k * c for k, c in enumerate(_C_LOW))[1:]
    return _piecewise(n, high, ((-0.5, low),))
