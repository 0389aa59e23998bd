"""Stems whose slips the load cell's noise hides: exact mode's step at each slip against the reader's.

Why: in a dense row the next stem takes over at nearly the force the last one let go of, so a slip
is a step of a few percent of the force; at a wheat row's 0.02 N of noise (8 % of a 0.25 N peak)
most are below what the reader can tell from the noise, and a row of 6 stems reads 1 or none. The
count then differs from t though nothing went wrong (EI needs the first m stems, and with u = t
only the first), and measuring again gives the same. The model says which: its row's curve
(exact mode's table, weightless: `trace_fit.hifi_unit_curve`) has a step at each slip, scaled here
by the first maximum read (so heads and friction scale it as they scale the force); a step below
HIDDEN_FACTOR times the reader's threshold (`StemCycles.threshold_n`) is one the reader is not
expected to find. Units: N.
"""

from __future__ import annotations

import functools

import numpy as np
from stemflex.config.processing import ProcessingSettings
from stemflex.daemon.pipeline.tracker import FinishedPlot
from stemflex.solver.trace_fit import UnitCurve

HIDDEN_FACTOR = 2.0  # a slip's step below this many thresholds: not expected to be found


def row_curve(settings: ProcessingSettings, plot: FinishedPlot, stems: int) -> UnitCurve | None:
    """Exact mode's whole-row curve of the plot's geometry with ``stems`` stems (Fx l^2 / EI against
    travel / l); None outside its table. A plot end reads it twice (the expected pattern, the hidden
    slips): built once per geometry."""
    g = plot.geometry
    length = g.length_mm
    return _curve(g.height_mm * settings.solver.height_factor / length, g.spacing_mm / length, stems,
                  settings.plots.bar_radius_mm / length)  # fmt: skip


@functools.lru_cache(maxsize=64)
def _curve(h: float, s: float, stems: int, r: float) -> UnitCurve | None:
    """`hifi_unit_curve` kept per geometry (only read: its arrays are never written)."""
    from stemflex.solver.trace_fit import hifi_unit_curve

    curve = hifi_unit_curve(h, s, stems, r)
    return None if isinstance(curve, str) else curve


def slip_steps(curve: UnitCurve) -> np.ndarray:
    """The curve's fall at each stem's slip (its units; the last stem's: to the row's end), from the
    two points the curve holds at each slip's travel."""
    steps = np.full(curve.slips.size, np.nan)
    for k, y in enumerate(curve.slips.tolist()):
        at = np.flatnonzero(np.abs(curve.y - y) <= 1e-9)
        if at.size:
            after = float(curve.f[at[-1]]) if at.size > 1 else 0.0
            steps[k] = float(curve.f[at[0]]) - after
    return steps


def hidden_count(curve: UnitCurve, first_max_n: float, threshold_n: float) -> int:
    """How many of the row's slips the reader is not expected to find: their step, scaled by the first
    maximum read (N) over the curve's own first maximum, below HIDDEN_FACTOR * threshold_n (N)."""
    from stemflex.solver.trace_fit import cycle_maxima

    first = float(cycle_maxima(curve)[0])
    if not (first > 0 and np.isfinite(first_max_n) and first_max_n > 0 and np.isfinite(threshold_n)):
        return 0
    steps = slip_steps(curve) * (first_max_n / first)
    return int(np.sum(np.abs(steps) < HIDDEN_FACTOR * threshold_n))
