"""Traces, plot sequences and the player behind every emulator (pure numpy, no device)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from stemflex.drivers.emulators import Player, PlayerConfig, PlotRun, Trace
from stemflex.drivers.emulators.socem import SOCEM_GARBAGE
from stemflex.drivers.emulators.trace import Motion


def test_trace_from_csv_and_its_errors(tmp_path: Path):
    good = tmp_path / "t.csv"
    good.write_text("x_mm,fx_n,note\n0,0,a\n10,2.5,b\n20,0,c\n")
    t = Trace.from_csv(good)
    assert t.length_mm == 20.0 and t.force_at(np.array([5.0, 10.0, 25.0])).tolist() == [1.25, 2.5, 0.0]
    bad = tmp_path / "bad.csv"
    bad.write_text("x,f\n0,1\n")
    with pytest.raises(ValueError, match="x_mm,fx_n"):
        Trace.from_csv(bad)
    with pytest.raises(ValueError, match="strictly increasing"):
        Trace(np.array([0.0, 1.0, 1.0]), np.zeros(3))


def test_solver_curve_as_trace():
    from stemflex.solver.curve import force_curve

    curve = force_curve(400.0, 200.0, 20.0, 5, 2e5)
    t = Trace.from_curve(curve)
    k = int(np.argmax(curve.fx_n))
    peak = t.force_at(np.array([curve.x_mm[k] - curve.x_mm[0]]))[0]
    assert peak == pytest.approx(float(np.max(curve.fx_n)))


def test_motion_plays_plots_with_the_bar_standing_still_between():
    a = Trace(np.array([0.0, 100.0]), np.array([1.0, 1.0]))
    b = Trace(np.array([50.0, 100.0]), np.array([2.0, 2.0]))  # x from 50: travel counts from its start
    m = Motion([PlotRun(a, 1.0), PlotRun(b, 2.0)], speed_mm_s=100.0)
    t = np.array([0.5, 1.5, 2.5, 3.0, 3.9, 4.25, 5.0])
    pos, force = m.at(t)
    np.testing.assert_allclose(pos, [0.0, 50.0, 100.0, 100.0, 100.0, 125.0, 150.0])
    np.testing.assert_allclose(force, [0.0, 1.0, 0.0, 0.0, 0.0, 2.0, 0.0])
    assert m.duration_s == 4.5
    assert (m.plot_index(1.5), m.plot_index(3.0), m.plot_index(4.25)) == (0, -1, 1)


def test_player_is_deterministic_and_counts_what_it_injects():
    cfg = PlayerConfig(rate_hz=1000, noise_n=0.1, dropout_rate=0.01, dropout_len=5, garbage_rate=0.05, seed=4)
    one = Player([Trace.ramp()], cfg, list(SOCEM_GARBAGE)).block(5000)
    two = Player([Trace.ramp()], cfg, list(SOCEM_GARBAGE)).block(5000)
    np.testing.assert_array_equal(one.force_n, two.force_n)
    assert one.garbage == two.garbage and 150 < len(one.garbage) < 350
    missing = 1 - one.sent.mean()
    assert 0.02 < missing < 0.09  # ~1 % of samples start a 5-sample dropout
    assert np.std(one.force_n[:900]) == pytest.approx(0.1, rel=0.15)  # noise on the standing bar
    with pytest.raises(ValueError, match="unknown garbage"):
        Player([Trace.ramp()], PlayerConfig(garbage_kinds=("cosmic",)), list(SOCEM_GARBAGE))
