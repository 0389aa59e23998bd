"""The numpy peak finder against scipy.signal.find_peaks (the reference): identical peaks and
prominences on noise, plateaus (rounded signals), ramps and the reference force curves."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import find_peaks, peak_prominences
from stemflex.daemon.pipeline.peak_finding import find_peaks_prominent, local_maxima, prominences
from stemflex.solver.curve import force_curve


def _signals() -> list[np.ndarray]:
    rng = np.random.default_rng(5)
    out = [np.zeros(0), np.zeros(2), np.zeros(5), np.array([0.0, 1.0, 1.0, 1.0, 0.0]), np.arange(50.0)]
    for n in (3, 4, 7, 64, 1000, 4097):
        out.append(rng.normal(size=n))
        out.append(np.round(rng.normal(size=n) * 3) / 3)  # many plateaus
        out.append(np.round(np.cumsum(rng.normal(size=n))))  # a random walk with flat runs
    curve = force_curve(180.0, 160.0, 25.0, 8, 2.0e5)
    fx = np.interp(np.linspace(0, curve.x_mm[-1], 3000), curve.x_mm, curve.fx_n)
    out += [fx, fx + rng.normal(scale=0.02, size=fx.size), np.round(fx, 2)]
    return out


@pytest.mark.parametrize("k", range(len(_signals())))
def test_equal_to_scipy(k: int) -> None:
    x = _signals()[k]
    peaks = local_maxima(x)
    expected_peaks = find_peaks(x)[0]
    assert np.array_equal(peaks, expected_peaks)
    if peaks.size:
        assert np.array_equal(prominences(x, peaks), peak_prominences(x, peaks)[0])  # bit for bit
    spread = float(np.ptp(x)) if x.size else 0.0
    for p in (np.finfo(float).tiny, 0.1 * spread, 0.5 * spread, 2.0 * spread):
        assert np.array_equal(find_peaks_prominent(x, p), find_peaks(x, prominence=p)[0])


def test_nonfinite_signals_go_to_scipy() -> None:
    x = np.array([0.0, 2.0, np.nan, 1.0, 3.0, 0.0, np.inf, 0.0])
    assert np.array_equal(find_peaks_prominent(x, 0.5), find_peaks(x, prominence=0.5)[0])
