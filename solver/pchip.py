"""Monotone cubic (PCHIP) interpolation in numpy alone, bit for bit scipy's ``PchipInterpolator``.

Why: importing ``scipy.interpolate`` pulls in scipy.optimize, scipy.special and scipy.spatial, about
0.45 s of every process that solves in exact mode (each replay, each worker), while the exact table
needs only PCHIP on a fixed grid. This is the subset it uses, with scipy's arithmetic in scipy's
order (scipy 1.17: ``PchipInterpolator._find_derivatives`` / ``_edge_case``, ``CubicHermiteSpline``'s
coefficients, ``PPoly`` evaluated in power form from the interval's left node, extrapolating), so
its values equal scipy's exactly; ``tests/test_pchip.py`` checks that against scipy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def _edge(h0: Array, h1: Array, m0: Array, m1: Array) -> Array:
    """One-sided three-point derivative at an end, kept shape-preserving (as scipy's ``_edge_case``)."""
    d = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    mask = np.sign(d) != np.sign(m0)
    mask2 = (np.sign(m0) != np.sign(m1)) & (np.abs(d) > 3.0 * np.abs(m0))
    return np.where(mask, 0.0, np.where(~mask & mask2, 3.0 * m0, d))


def _derivatives(x: Array, y: Array) -> Array:
    """PCHIP node derivatives along axis 0 (x shaped (n, 1, ...) to broadcast against y)."""
    hk = x[1:] - x[:-1]
    mk = (y[1:] - y[:-1]) / hk
    if y.shape[0] == 2:
        return np.concatenate([mk, mk])
    smk = np.sign(mk)
    condition = (smk[1:] != smk[:-1]) | (mk[1:] == 0) | (mk[:-1] == 0)
    w1 = 2 * hk[1:] + hk[:-1]
    w2 = hk[1:] + 2 * hk[:-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        whmean = (w1 / mk[:-1] + w2 / mk[1:]) / (w1 + w2)
        inner = np.where(condition, 0.0, 1.0 / whmean)
    first = _edge(hk[0], hk[1], mk[0], mk[1])
    last = _edge(hk[-1], hk[-2], mk[-1], mk[-2])
    return np.concatenate([first[None], inner, last[None]])


class PchipInterpolator:
    """PCHIP through (x, y) along ``axis`` of y; called at points, it extrapolates with the end cubics.
    ``c``: the local cubics' coefficients (4, len(x) - 1, ...), highest power first, in t = x - x_i."""

    def __init__(self, x: ArrayLike, y: ArrayLike, axis: int = 0) -> None:
        xs = np.asarray(x, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        axis = axis % ya.ndim
        dx = np.diff(xs)
        if xs.ndim != 1 or xs.size < 2 or xs.size != ya.shape[axis]:
            raise ValueError(f"x of shape {xs.shape} does not match y of shape {ya.shape} along axis {axis}")
        if not (np.isfinite(xs).all() and np.isfinite(ya).all()) or (dx <= 0).any():
            raise ValueError("x must be finite and strictly increasing, y finite")
        ya = np.moveaxis(ya, axis, 0)
        shape = (xs.size,) + (1,) * (ya.ndim - 1)
        dk = _derivatives(xs.reshape(shape), ya)
        dxr = dx.reshape((dx.size,) + (1,) * (ya.ndim - 1))
        slope = np.diff(ya, axis=0) / dxr
        t = (dk[:-1] + dk[1:] - 2 * slope) / dxr
        self.c: Array = np.stack((t / dxr, (slope - dk[:-1]) / dxr - t, dk[:-1], ya[:-1]))
        self.x = xs
        self.axis = axis

    def __call__(self, points: ArrayLike) -> Array:
        p = np.asarray(points, dtype=np.float64)
        flat = p.ravel()
        i = np.clip(np.searchsorted(self.x, flat, side="right") - 1, 0, self.x.size - 2)
        s = (flat - self.x[i]).reshape((flat.size,) + (1,) * (self.c.ndim - 2))
        c = self.c[:, i]
        # power form as scipy's _ppoly.evaluate: c3 + c2 s + c1 s^2 + c0 s^3, left to right
        z2 = s * s
        out = ((0.0 + c[3]) + c[2] * s + c[1] * z2) + c[0] * (z2 * s)
        out = out.reshape(p.shape + self.c.shape[2:])
        if self.axis:
            order = list(range(out.ndim))
            order = order[p.ndim : p.ndim + self.axis] + order[: p.ndim] + order[p.ndim + self.axis :]
            out = out.transpose(order)
        return out
