"""One discretized inextensible stem (a discrete elastica) and the geometry its contacts need.

Why a module of its own: `hifi_row` assembles rows of these stems; everything here is a pure function of
the segment angles, vectorized with numpy, with exact first and second derivatives for Newton.

Dimensionless: stem length 1, EI 1 (lengths in units of l, forces in EI/l^2). A stem of n segments of
length ds = 1/n, segment angles theta_j (from the vertical, positive toward +x) at the segment
midpoints. Bending energy U = 1/(2 ds) [2 theta_1^2 + sum_j (theta_j - theta_{j-1})^2]: curvature
differences between midpoints, the clamp seen from the first midpoint at ds/2 (hence the factor 2),
no energy in the last half segment (free end). This is second order in ds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def bending_matrix(n_segments: int) -> Array:
    """Stiffness K (n x n) of U = theta^T K theta / 2 for a clamped-free stem of unit length and EI."""
    n = n_segments
    ds = 1.0 / n
    main = np.full(n, 2.0)
    main[-1] = 1.0
    main[0] = 3.0 if n > 1 else 2.0  # clamp spring (2) + the spring to segment 2 (1)
    k = np.diag(main) - np.diag(np.ones(n - 1), 1) - np.diag(np.ones(n - 1), -1)
    return k / ds


def node_positions(theta: Array, x_base: float) -> tuple[Array, Array]:
    """Node coordinates (n + 1 each, base first) of the stem with segment angles theta."""
    ds = 1.0 / theta.shape[-1]
    x = np.concatenate(([x_base], x_base + ds * np.cumsum(np.sin(theta))))
    y = np.concatenate(([0.0], ds * np.cumsum(np.cos(theta))))
    return x, y


def tip_jacobian(theta: Array) -> tuple[Array, Array]:
    """d(x_tip)/d(theta), d(y_tip)/d(theta)."""
    ds = 1.0 / theta.shape[-1]
    return ds * np.cos(theta), -ds * np.sin(theta)


@dataclass(frozen=True)
class LevelCrossing:
    """Where the stem's centreline crosses the height Y: x there, and its derivatives.

    Inside segment j (0-based): X(theta, Y) = x_j + (Y - y_j) tan(theta_j) (x_j, y_j its lower node).
    Within `blend` * ds of an inner node the two segments' lines are joined by a parabola in Y, so X is
    C1: a contact point sliding over a node sees the normal turn continuously (a polyline's kink has no
    equilibrium for a frictionless point and stalls Newton). The gradient of X is the generalized force
    of a unit *horizontal* component of a force normal to the curve, so a multiplier on a horizontal
    gap is directly the horizontal contact force.
    """

    x: float
    segment: int
    tau: float  # fraction along the crossed segment (0 at its lower node); > 1 past the tip
    grad: Array  # dX/dtheta (n,)
    hess: Array  # d2X/dtheta2 (n, n)
    dx_dy: float  # dX/dY, the slope dx/dy of the curve there
    d2x_dtheta_dy: Array  # d2X/dtheta dY (n,)
    d2x_dy2: float


BLEND = 0.1


def level_crossing(
    theta: Array, x_base: float, y_level: float, segment: int | None = None, blend: float = BLEND
) -> LevelCrossing:
    """The first crossing of height y_level by the stem (extrapolating the last segment past the tip).

    ``segment`` forces the crossed segment and turns blending off (the contact pinned at the tip).
    """
    n = theta.shape[-1]
    ds = 1.0 / n
    x, y = node_positions(theta, x_base)
    if segment is None:
        above = np.nonzero(y[1:] >= y_level)[0]
        j = int(above[0]) if above.size else n - 1
        delta = blend * ds
        if j < n - 1 and y[j + 1] - y_level < delta:
            return _blended(theta, x, y, j, y_level, delta)
        if j > 0 and y_level - y[j] < delta:
            return _blended(theta, x, y, j - 1, y_level, delta)
    else:
        j = segment
    tj = theta[j]
    cj = np.cos(tj)
    tan_j = np.tan(tj)
    sec2 = 1.0 / (cj * cj)
    rise = y_level - y[j]
    grad = np.zeros(n)
    st, ct = np.sin(theta[:j]), np.cos(theta[:j])
    grad[:j] = ds * (ct + st * tan_j)
    grad[j] = rise * sec2
    hess = np.zeros((n, n))
    idx = np.arange(j)
    hess[idx, idx] = ds * (-st + ct * tan_j)
    hess[idx, j] = hess[j, idx] = ds * st * sec2
    hess[j, j] = 2.0 * rise * sec2 * tan_j
    d2 = np.zeros(n)
    d2[j] = sec2
    return LevelCrossing(
        x=float(x[j] + rise * tan_j),
        segment=j,
        tau=float(rise / (ds * cj)),
        grad=grad,
        hess=hess,
        dx_dy=float(tan_j),
        d2x_dtheta_dy=d2,
        d2x_dy2=0.0,
    )


def _blended(theta: Array, x: Array, y: Array, j: int, y_level: float, delta: float) -> LevelCrossing:
    """X near the node v between segments j and j + 1: x_v + a (Y - y_v) + (b - a) w^2 / (4 delta).

    a, b = tan(theta_j), tan(theta_j+1), w = Y - y_v + delta in [0, 2 delta]; C1 with both lines.
    """
    n = theta.shape[-1]
    ds = 1.0 / n
    v = j + 1
    a, b = np.tan(theta[j]), np.tan(theta[j + 1])
    sa2, sb2 = 1.0 + a * a, 1.0 + b * b  # sec^2
    dy = y_level - y[v]
    w = dy + delta
    q = w * w / (4.0 * delta)
    r = w / (2.0 * delta)
    sigma = a + (b - a) * r  # local slope dX/dY
    c = np.zeros(n)
    e = np.zeros(n)
    c[:v] = ds * np.cos(theta[:v])  # d x_v / d theta
    e[:v] = -ds * np.sin(theta[:v])  # d y_v / d theta
    big_a = np.zeros(n)
    big_b = np.zeros(n)
    big_a[j] = sa2
    big_b[j + 1] = sb2
    grad = c - sigma * e + (dy - q) * big_a + q * big_b
    d_c = np.zeros(n)
    d_e = np.zeros(n)
    d_c[:v] = -ds * np.sin(theta[:v])
    d_e[:v] = -ds * np.cos(theta[:v])
    hess = np.diag(d_c - sigma * d_e)
    hess[j, j] += (dy - q) * 2.0 * sa2 * a
    hess[j + 1, j + 1] += q * 2.0 * sb2 * b
    diff = big_b - big_a
    hess -= np.outer(e, big_a) + np.outer(big_a, e)
    hess -= r * (np.outer(diff, e) + np.outer(e, diff))
    hess += (b - a) / (2.0 * delta) * np.outer(e, e)
    d_sigma = big_a + diff * r - (b - a) * e / (2.0 * delta)
    return LevelCrossing(
        x=float(x[v] + a * dy + (b - a) * q),
        segment=j if dy < 0 else j + 1,
        tau=float((y_level - y[j]) / (ds * np.cos(theta[j])) if dy < 0 else dy / (ds * np.cos(theta[j + 1]))),
        grad=grad,
        hess=hess,
        dx_dy=float(sigma),
        d2x_dtheta_dy=d_sigma,
        d2x_dy2=float((b - a) / (2.0 * delta)),
    )
