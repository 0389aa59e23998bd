"""The reference in the project's units: a row of identical stems, or of stems that differ, in mm,
N and N*mm^2, masses in g.

Why a module of its own: the solver works in units of the (reference) stem; the conversions to and
from mm and N, and the checks of the inputs in those units, are written here once for both entry
points (`stemflex simulate`, the virtual field, the exact-mode tables).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from stemflex.solver.hifi_row.geometry import DEFAULT_SEGMENTS
from stemflex.solver.hifi_row.run import run_row
from stemflex.solver.hifi_row.trace import RowTrace
from stemflex.solver.hifi_row.uneven import UnevenRow
from stemflex.solver.loads import GRAVITY_MM_S2, StemLoads

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RowSimulation:
    """A row simulation in physical units (mm, N): the trace and the per-stem peaks."""

    x_mm: Array
    fx_n: Array
    fy_n: Array
    front: NDArray[np.int64]
    slip: NDArray[np.bool_]
    fx_peaks_n: Array
    f_peaks_n: Array
    fx_peak_x_mm: Array
    in_contact_at_peak: NDArray[np.int64]
    slip_x_mm: Array  # bar position at which each stem went under it
    fold_slips: list[int]  # stems that snapped at a fold of the path before their tip reached the bar
    shapes_mm: Array | None  # (states, t, n + 1, 2)


def simulate_row(
    length_mm: float,
    height_mm: float,
    spacing_mm: float,
    stems: int,
    ei_n_mm2: float,
    *,
    segments: int = DEFAULT_SEGMENTS,
    max_step_mm: float | None = None,
    keep_shapes: bool = False,
    bar_radius_mm: float = 0.0,
    loads: StemLoads | None = None,
) -> RowSimulation:
    """Simulate the bar's pass through a row of `stems` stems; forces in N, positions in mm.

    bar_radius_mm: a round bar (0: a point); x_mm is then the position of its centre. loads: each
    stem's head and own mass (g) and the bar's friction (None: the paper's weightless, frictionless
    stems).
    """
    if length_mm <= 0 or ei_n_mm2 <= 0:
        raise ValueError("length and EI must be > 0")
    loads = StemLoads() if loads is None else loads
    if loads.stem_friction > 0.0:
        raise ValueError("friction between stems is not modelled by the reference (stem_friction must be 0)")
    loads_hat = loads.dimensionless(ei_n_mm2, length_mm)
    tr = _run_in_mm(length_mm, height_mm, spacing_mm / length_mm, stems, segments, max_step_mm, keep_shapes,
                    bar_radius_mm, None, loads_hat)  # fmt: skip
    return _to_mm(tr, length_mm, ei_n_mm2 / length_mm**2, 0.0, keep_shapes)


def _run_in_mm(
    l0_mm: float, height_mm: float, spacing: float, stems: int, segments: int, max_step_mm: float | None,
    keep_shapes: bool, bar_radius_mm: float, row: UnevenRow | None,
    loads_hat: tuple[ArrayLike, ArrayLike, float], first_only: bool = False,
) -> RowTrace:  # fmt: skip
    """`run_row` with the bar's height, step and radius in mm made units of l0_mm (the reference stem's
    length; default step l0 / 200); loads_hat: (head, own weight, bar friction) as `run_row` takes them."""
    step = 0.005 if max_step_mm is None else max_step_mm / l0_mm
    head, stem_weight, bar_friction = loads_hat
    return run_row(height_mm / l0_mm, spacing, stems, segments=segments, max_step=step,
                   keep_shapes=keep_shapes, bar_radius=bar_radius_mm / l0_mm, row=row, head=head,
                   stem_weight=stem_weight, bar_friction=bar_friction, first_only=first_only)  # fmt: skip


def _to_mm(tr: RowTrace, length_mm: float, f_scale: float, x0_mm: float, keep_shapes: bool) -> RowSimulation:
    """A dimensionless trace in mm and N (lengths times length_mm, forces times f_scale, x shifted)."""
    shift = np.array([x0_mm, 0.0])
    return RowSimulation(
        x_mm=np.asarray(tr.xb) * length_mm + x0_mm,
        fx_n=np.asarray(tr.fx) * f_scale,
        fy_n=np.asarray(tr.fy) * f_scale,
        front=np.asarray(tr.front, dtype=np.int64),
        slip=np.asarray(tr.slip, dtype=bool),
        fx_peaks_n=tr.peak_fx * f_scale,
        f_peaks_n=tr.peak_f * f_scale,
        fx_peak_x_mm=tr.peak_xb * length_mm + x0_mm,
        in_contact_at_peak=tr.peak_in_contact,
        slip_x_mm=tr.slip_xb * length_mm + x0_mm,
        fold_slips=list(tr.fold_slips),
        shapes_mm=np.asarray(tr.shapes) * length_mm + shift if keep_shapes else None,
    )


def uneven_row_mm(
    x_mm: ArrayLike, length_mm: ArrayLike, ei_n_mm2: ArrayLike
) -> tuple[UnevenRow, float, float]:
    """The dimensionless row of stems at x_mm (bases), length_mm, ei_n_mm2, with its scales (l_0, EI_0).

    Stem 0 (the first the bar meets) is the reference: lengths / l_0, EI / EI_0, bases (x - x_0) / l_0.
    """
    x = np.asarray(x_mm, dtype=float).ravel()
    length = np.asarray(length_mm, dtype=float).ravel()
    ei = np.asarray(ei_n_mm2, dtype=float).ravel()
    if not (x.size == length.size == ei.size) or x.size < 1:
        raise ValueError("x_mm, length_mm and ei_n_mm2 need one value per stem (at least one stem)")
    both = np.concatenate([length, ei])
    if not (np.all(np.isfinite(both)) and np.all(both > 0)):
        raise ValueError("stem lengths and EI must be finite and > 0")
    l0, ei0 = float(length[0]), float(ei[0])
    return UnevenRow((x - x[0]) / l0, length / l0, ei / ei0), l0, ei0


def simulate_uneven_row(
    x_mm: ArrayLike,
    length_mm: ArrayLike,
    ei_n_mm2: ArrayLike,
    height_mm: float,
    *,
    segments: int = DEFAULT_SEGMENTS,
    max_step_mm: float | None = None,
    keep_shapes: bool = False,
    bar_radius_mm: float = 0.0,
    head_mass_g: ArrayLike = 0.0,
    stem_mass_g: ArrayLike = 0.0,
    bar_friction: float = 0.0,
    first_only: bool = False,
) -> RowSimulation:
    """The bar's pass through a row of stems that differ: stem i based at x_mm[i], length_mm[i],
    ei_n_mm2[i] (N*mm^2); forces in N, bar positions in mm in the frame of x_mm (the bar meets stem 0
    at x_mm[0]). The bar height must be below the shortest stem's tip. head_mass_g, stem_mass_g: each
    stem's head and own mass, g (one value or one per stem); bar_friction: the bar's Coulomb
    coefficient; first_only: until the first stem has slipped (its cycle alone)."""
    row, l0, ei0 = uneven_row_mm(x_mm, length_mm, ei_n_mm2)
    head_hat, q_hat = stem_weights_hat(head_mass_g, stem_mass_g, l0 * row.lengths, l0, ei0)
    if not 0 < height_mm < l0 * float(np.min(row.lengths)):
        raise ValueError(
            f"bar height {height_mm:g} mm must be between 0 and the shortest stem "
            f"({l0 * float(np.min(row.lengths)):g} mm)"
        )
    spacing = row.mean_spacing if row.stems > 1 else 1.0
    tr = _run_in_mm(l0, height_mm, spacing, row.stems, segments, max_step_mm, keep_shapes, bar_radius_mm, row,
                    (head_hat, q_hat, bar_friction), first_only)  # fmt: skip
    return _to_mm(tr, l0, ei0 / l0**2, float(np.asarray(x_mm, dtype=float).ravel()[0]), keep_shapes)


def stem_weights_hat(
    head_mass_g: ArrayLike, stem_mass_g: ArrayLike, length_mm: Array, l0_mm: float, ei0_n_mm2: float
) -> tuple[Array, Array]:
    """Per stem (head W l_0^2 / EI_0, own weight q l_0^3 / EI_0) of masses in g on stems of length_mm."""
    t = length_mm.size
    head = np.broadcast_to(np.asarray(head_mass_g, dtype=float), (t,))
    stem = np.broadcast_to(np.asarray(stem_mass_g, dtype=float), (t,))
    for name, v in (("head_mass_g", head), ("stem_mass_g", stem)):
        if not (np.all(np.isfinite(v)) and np.all(v >= 0.0)):
            raise ValueError(f"{name} must be finite and >= 0 (one value or one per stem)")
    g_n = GRAVITY_MM_S2 * 1e-6  # N per g
    return head * g_n * l0_mm**2 / ei0_n_mm2, stem * g_n / length_mm * l0_mm**3 / ei0_n_mm2
