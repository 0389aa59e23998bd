"""The bar radius argument shared by the solver models: checked the same way everywhere (mm, >= 0)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def bar_radius_array(bar_radius_mm: ArrayLike, size: int) -> tuple[NDArray[np.float64], dict[int, str]]:
    """bar_radius_mm broadcast to (size,) and the rows where it is not a finite number >= 0."""
    try:
        r = np.broadcast_to(np.asarray(bar_radius_mm, dtype=float), (size,)).astype(float).ravel()
    except (TypeError, ValueError):
        raise ValueError(
            f"bar_radius_mm must be a number or an array of {size} numbers, got {bar_radius_mm!r}"
        ) from None
    bad = ~(np.isfinite(r) & (r >= 0))
    return r, {
        int(i): f"bar_radius_mm must be a finite number >= 0 (bar_radius_mm={r[i]:g})"
        for i in np.nonzero(bad)[0]
    }
