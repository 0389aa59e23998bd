"""``find_peaks(x, prominence=p)`` of scipy.signal in numpy: the same peaks, bit for bit.

scipy.signal costs more to import than a replay of a minute of data takes (it pulls in scipy.stats
and its array-API wrappers), and the pipeline needs one call of it: local maxima (a plateau's middle
sample, rounded down, as scipy does) kept when their prominence is at least ``p``. The prominence
is found for all candidates at once with sparse tables (range maximum and minimum over powers of
two): the base of a peak on each side is where the signal first rises above the peak, and the
prominence is the peak minus the higher of the two minima in between, the same comparisons and one
subtraction as scipy's loop, so the results are identical (tests/test_peak_finding.py compares). A
signal with NaN or infinities goes to scipy itself.
"""

from __future__ import annotations

import numpy as np


def local_maxima(x: np.ndarray) -> np.ndarray:
    """Indices of the local maxima of ``x`` (flat tops: the middle sample, rounded down); as
    scipy.signal's ``_local_maxima_1d``."""
    n = x.size
    if n < 3:
        return np.empty(0, np.intp)
    change = np.flatnonzero(x[1:] != x[:-1]) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change - 1, [n - 1]))
    inner = (starts >= 1) & (ends <= n - 2)
    starts, ends = starts[inner], ends[inner]
    top = x[starts]
    peak = (x[starts - 1] < top) & (x[ends + 1] < top)
    return ((starts[peak] + ends[peak]) // 2).astype(np.intp)


def _tables(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row k: max / min of x[i : i + 2**k] (padded with +inf / -inf past the end)."""
    n = x.size
    levels = max(1, int(n).bit_length())
    high = np.full((levels, n), np.inf)
    low = np.full((levels, n), -np.inf)
    high[0], low[0] = x, x
    for k in range(1, levels):
        half, width = 1 << (k - 1), 1 << k
        m = n - width + 1
        if m <= 0:
            break
        high[k, :m] = np.maximum(high[k - 1, :m], high[k - 1, half : half + m])
        low[k, :m] = np.minimum(low[k - 1, :m], low[k - 1, half : half + m])
    return high, low


def prominences(x: np.ndarray, peaks: np.ndarray) -> np.ndarray:
    """scipy.signal.peak_prominences(x, peaks)[0] (no window), for finite ``x``."""
    n = x.size
    if peaks.size == 0:
        return np.empty(0)
    high, low = _tables(x)
    v = x[peaks]
    left = peaks.astype(np.int64)
    right = left.copy()
    for k in range(high.shape[0] - 1, -1, -1):
        step = 1 << k
        cand = left - step  # block [left - step, left - 1] all <= v: extend
        ok = cand >= 0
        ok &= high[k, np.where(ok, cand, 0)] <= v
        left = np.where(ok, cand, left)
        cand = right + 1  # block [right + 1, right + step]
        ok = right + step <= n - 1
        ok &= high[k, np.where(ok, cand, 0)] <= v
        right = np.where(ok, right + step, right)
    return v - np.maximum(_range_min(low, left, peaks), _range_min(low, peaks, right))


def _range_min(low: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """min(x[a..b]) (inclusive) per pair, from the min table."""
    length = b - a + 1
    k = np.log2(length).astype(np.int64)  # exact for integers below 2**52
    k -= (1 << k) > length  # guard against rounding up
    return np.minimum(low[k, a], low[k, b - (1 << k) + 1])


def find_peaks_prominent(x: np.ndarray, prominence: float) -> np.ndarray:
    """``scipy.signal.find_peaks(x, prominence=prominence)[0]``."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError("x must be a 1-D array")
    if not np.all(np.isfinite(x)):
        from scipy.signal import find_peaks

        return find_peaks(x, prominence=prominence)[0]
    peaks = local_maxima(x)
    return peaks[prominence <= prominences(x, peaks)]
