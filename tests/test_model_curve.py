"""The curve drawn over a plot is the curve of the model and estimator that solved it.

Against the large-deflection reference's own trace of an 8-stem row (tests/data/, made with
`stemflex simulate --length 180 --height 160 --spacing 25 --beams 8 --ei 200000`): exact mode's
curve at the whole-trace fit's EI and offset lies on the reference's stem maxima (within the exact
table's documented 0.68 %, docs/hifi.md) at their travel, where the closed form's curve at that
same EI would stand about 5 % higher: the page once drew the latter, so right results looked wrong.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from stemflex.daemon.results.model_curve import solved_curve, used_label
from stemflex.drivers.emulators.trace import Trace
from stemflex.solver.trace_fit import fit_trace

REFERENCE = Path(__file__).parent / "data" / "reference_row_l180_h160_s25_t8_ei2e5.csv"
GEOMETRY = {"length_mm": 180.0, "height_mm": 160.0, "spacing_mm": 25.0}
TABLE_ACCURACY = 0.0068  # exact mode against the reference, over the validation grid (docs/hifi.md)


def _reference() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The trace, and each stem's slip: where the force drops (read off the data, not a model)."""
    trace = Trace.from_csv(REFERENCE)
    x, f = np.asarray(trace.x_mm), np.asarray(trace.fx_n)
    drops = np.nonzero(np.diff(f) < -0.05 * f.max())[0]
    return x, f, x[drops], f[drops]


def test_exact_mode_whole_trace_curve_lies_on_the_reference() -> None:
    x, f, slip_x, slip_f = _reference()
    assert slip_x.size == 8
    fit = fit_trace(x, f, **GEOMETRY, stems=8, model="hifi")
    assert not fit.error
    result = {**GEOMETRY, "model": "hifi", "estimator": "trace", "ei_n_mm2": fit.ei_n_mm2, "beams": 8}
    curve = solved_curve(result, slip_x.tolist(), samples_x_mm=x, samples_fx_n=f)
    assert curve.model == "hifi" and curve.placed == "trace_fit" and not curve.notes
    assert "exact mode" in curve.label and "whole trace" in curve.label
    m = 5  # t + 1 - u for this row (u = 4)
    # each stem's value at its slip, where the reference slips (the fit's offset, not the first peak)
    assert np.max(np.abs(curve.peak_x_mm - slip_x)) < 0.5  # mm; the reference's x step is 0.25 mm
    assert np.max(np.abs(curve.peak_fx_n[:m] / slip_f[:m] - 1)) <= TABLE_ACCURACY
    # the closed form's curve at this EI stands clearly off the same peaks
    closed = solved_curve({**result, "model": "prbm", "estimator": "peaks"}, slip_x.tolist())
    assert closed.model == "prbm" and closed.placed == "first_peak"
    assert np.min(closed.peak_fx_n[:m] / slip_f[:m] - 1) > 0.03


def test_peaks_estimator_curve_sits_on_the_first_peak_and_says_why_not_otherwise() -> None:
    _, _, slip_x, _ = _reference()
    result = {**GEOMETRY, "model": "hifi", "estimator": "peaks", "ei_n_mm2": 2e5, "beams": 8}
    curve = solved_curve(result, slip_x.tolist())
    assert curve.placed == "first_peak" and curve.peak_x_mm[0] == pytest.approx(slip_x[0], abs=1e-9)
    # a whole-trace result without its samples is drawn on the first peak, and says so
    traced = solved_curve({**result, "estimator": "trace"}, slip_x.tolist())
    assert traced.placed == "first_peak" and traced.notes
    with pytest.raises(ValueError, match="no EI"):
        solved_curve({**result, "ei_n_mm2": None}, slip_x.tolist())
    with pytest.raises(ValueError, match="model"):
        solved_curve({**result, "model": "auto"}, slip_x.tolist())


def test_exact_mode_with_loads_draws_the_loaded_first_peak() -> None:
    """Masses or friction taken by exact mode's first-m-peaks solve: the loaded model's first peak at
    the result's EI is the Fx it was solved from, so the curve's first peak is that Fx (the weightless
    unit curve scaled); where the solve did not take them, the weightless curve as it is."""
    _, _, slip_x, _ = _reference()
    bare = {**GEOMETRY, "model": "hifi", "estimator": "peaks", "ei_n_mm2": 2e5, "beams": 8, "flags": []}
    weightless = solved_curve(bare, slip_x.tolist())
    fx = 0.9 * float(weightless.peak_fx_n[0])  # a head softens the stem: the same EI, a lower peak
    for loads in ({"head_mass_g": 2.5}, {"stem_mass_g": 1.0}, {"bar_friction": 0.15},
                  {"bar_friction_fitted": 0.1}):  # fmt: skip
        loaded = solved_curve({**bare, "fx_peak_n": fx, **loads}, slip_x.tolist())
        assert loaded.peak_fx_n[0] == pytest.approx(fx, rel=1e-12), loads
        np.testing.assert_allclose(loaded.fx_n, 0.9 * weightless.fx_n, rtol=1e-12)
        np.testing.assert_array_equal(loaded.peak_x_mm, weightless.peak_x_mm)  # placed as before
        assert any("0.900" in n and "weightless" in n for n in loaded.notes), loaded.notes
    # not taken: none declared, flagged not modelled (the closed form, the whole-trace fit)
    for other in ({"head_mass_g": 0.0, "bar_friction_fitted": None},
                  {"head_mass_g": 2.5, "flags": ["loads_not_modelled"]}):  # fmt: skip
        drawn = solved_curve({**bare, "fx_peak_n": fx, **other}, slip_x.tolist())
        np.testing.assert_array_equal(drawn.fx_n, weightless.fx_n)
        assert not drawn.notes


def test_used_label_agrees_with_m() -> None:
    assert used_label(5, 5, "peaks") == "the m = 5 peaks averaged"
    assert used_label(5, 1, "peaks") == "1 peak averaged, standing for the m = 5 stems"
    assert used_label(5, 5, "trace") == "the first m = 5 peaks (EI from the whole trace)"
    assert used_label(5, 4, "trace") == "the first 4 peaks found, of m = 5 (EI from the whole trace)"
