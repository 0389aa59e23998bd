"""The bar radius argument shared by the solver models: checked the same way everywhere (mm, >= 0)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def widen(length_mm: ArrayLike, bar_radius_mm: ArrayLike, *others: ArrayLike | None) -> ArrayLike:
    """length_mm broadcast to the radius's shape too, so the solver's inputs include the radius's rows."""
    if np.ndim(bar_radius_mm) == 0:
        return length_mm
    shapes = [np.shape(a) for a in (length_mm, bar_radius_mm, *others) if a is not None]
    try:
        shape = np.broadcast_shapes(*shapes)
    except ValueError:
        why = f"bar_radius_mm{np.shape(bar_radius_mm)} does not broadcast with the other arguments"
        raise ValueError(why) from None
    return np.broadcast_to(np.asarray(length_mm, dtype=float), shape)


def bar_radius_array(bar_radius_mm: ArrayLike, size: int) -> tuple[NDArray[np.float64], dict[int, str]]:
    """bar_radius_mm broadcast to (size,) and the rows where it is not a finite number >= 0."""
    try:
        r = np.asarray(bar_radius_mm, dtype=float)
        r = (np.full(size, float(r)) if r.ndim == 0 else r.ravel()).astype(float)
    except (TypeError, ValueError):
        why = f"bar_radius_mm must be a number or an array of numbers, got {bar_radius_mm!r}"
        raise ValueError(why) from None
    if r.size != size:
        r = np.broadcast_to(r, (size,)).astype(float)
    bad = ~(np.isfinite(r) & (r >= 0))
    text = "bar_radius_mm must be a finite number >= 0 (bar_radius_mm={:g})"
    return r, {int(i): text.format(r[i]) for i in np.nonzero(bad)[0]}
