"""The Newton step of a row of stems: a block-tridiagonal solve instead of one dense LU.

Stem b touches only stems b - 1 and b + 1, so the row's Jacobian is block tridiagonal (one n x n
block per stem) apart from the bar's unknowns (its contact multiplier, and its position in the
slip state), which couple only to the front stem and join its block. Block elimination (scipy's LU
on each stem's block) costs about nb (n^3) instead of (nb n)^3: a few times less for the 8-stem
rows of the validation grid.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dgetrf, dgetrs

Array = np.ndarray


def solve_stem_blocks(jac: Array, rhs: Array, n: int, stems: int) -> Array:
    """Solve ``jac @ x = rhs`` for the unknowns [stem 0 (n), ..., stem stems-1 (n), bar extras].

    Only the blocks on, above and below the diagonal are read (the caller's structure); the bar's
    extras are solved with stem 0's block (``stems`` = 1: one dense LU). LAPACK's getrf/getrs are
    called directly: scipy.linalg's wrappers cost more than a 48 x 48 factorization. Raises
    ValueError on a singular block (a failed step).
    """
    nt = n * stems
    first = np.r_[0:n, nt : jac.shape[0]]  # stem 0 and the bar's unknowns
    couplings, partial = [], []
    schur = jac[np.ix_(first, first)]
    carry = rhs[first]
    for b in range(stems):
        lu, piv, info = dgetrf(schur, overwrite_a=True)
        if info != 0:
            raise ValueError("singular block")
        y, info = dgetrs(lu, piv, carry)
        partial.append(y)
        if b + 1 == stems:
            break
        nxt = slice((b + 1) * n, (b + 2) * n)
        if b == 0:
            upper, lower = jac[first, nxt], jac[nxt][:, first]
        else:
            here = slice(b * n, (b + 1) * n)
            upper, lower = jac[here, nxt], jac[nxt, here]
        coupled, info = dgetrs(lu, piv, upper)  # S_b^-1 U_b
        couplings.append(coupled)
        schur = jac[nxt, nxt] - lower @ coupled
        carry = rhs[nxt] - lower @ y
    x = np.empty_like(rhs)
    nxt_x = partial[-1]
    for b in range(stems - 1, -1, -1):
        if b < stems - 1:
            nxt_x = partial[b] - couplings[b] @ nxt_x
        x[first if b == 0 else slice(b * n, (b + 1) * n)] = nxt_x
    if not np.all(np.isfinite(x)):
        raise ValueError("singular block")
    return x
