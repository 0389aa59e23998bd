"""The PRBM of multiple inline interacting cantilevers (Bebee, Stubbs and Robertson 2021, Sec. 2).

Forward (EI -> forces) and inverse (F_peak or Fx_peak -> EI) share one code path: the geometry at the
first stem's maximum deflection depends only on l, h, s, t and the force-direction assumption, and every
force is proportional to the spring constant K = gamma_1 K_Theta(n_1) EI / l. So the solver computes
F/K once and scales. Everything is vectorized over configurations; the only Python loops run over
stems in the chain and over fixed-point iterations, each on the rows still active.

Conventions where the paper is not explicit (see docs/solver.md):
- every stem's gamma_i and theta_o,i come from its own load ratio n_i = tan(theta_o,i), i.e. the force
  that loads stem i is taken perpendicular to its own end for the PRBM coefficients (paper: "for each
  beam, phi_i is used to determine n_i", Eqs. A4-A6), whatever Table 3 assumption is chosen; the Table 3
  assumption sets the direction phi_{i,i-1} of the contact forces in the moment equations (Eqs. 11-15).
- stem i's angle follows from Eq. 6 (its link passes through stem i-1's tip, both pivots at the same
  height), so only stem 1 needs the coupled gamma/Theta iteration of Fig. 4; stems i > 1 iterate n_i.
- K is the first stem's (all stems are identical, Sec. 2.1).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from stemflex.solver import fits
from stemflex.solver.flags import Flag
from stemflex.solver.result import SolveResult

FloatArray = NDArray[np.float64]

FORCE_DIRECTIONS: tuple[str, ...] = ("beam_i", "beam_next", "mean")
GAMMA_TOL = 1e-13  # convergence of gamma and n between two iterations (absolute; n relative to 1 + n)
MAX_ITER = 200
MAX_STEMS = 5000  # a chain longer than this is reported as an error (spacing far too small)
DEFLECTION_LIMIT_RAD = math.radians(50.0)
HEIGHT_RATIO_LIMIT = 0.9
PAPER_HEIGHT_FACTOR = 1.0085  # Sec. 4.2 correction of h

_HALF_PI = 0.5 * math.pi
# an end angle this close to 90 deg has no meaningful PRBM load ratio (n = tan(theta_o) -> inf)
_THETA_O_MAX = _HALF_PI - 1e-6

# failure codes of the first-stem iteration
_FAIL_NONE, _FAIL_BELOW_PIVOT, _FAIL_END_ANGLE = 0, 1, 2


@dataclass(frozen=True)
class StemState:
    """Converged PRBM state of one stem for a set of rows (arrays of equal length)."""

    theta: FloatArray
    theta_o: FloatArray
    n: FloatArray
    gamma: FloatArray
    converged: NDArray[np.bool_]
    fail: NDArray[np.int8]


def _iterate_first_stem(
    length: FloatArray,
    target: FloatArray,
    theta_of: Callable[[FloatArray, FloatArray, FloatArray], FloatArray],
) -> StemState:
    """Fig. 4: start at n = 0, gamma = 0.8517; Theta from gamma, theta_o = c(n) Theta, n = tan theta_o,
    gamma = gamma(n); repeat until gamma and n stop changing. `theta_of(gamma, length, target)` is
    Eq. 2 (target = bar height) or its x-form (target = tip x). Only unconverged rows are iterated."""
    size = length.shape[0]
    gam = np.full(size, fits.GAMMA_START)
    n = np.zeros(size)
    converged = np.zeros(size, dtype=bool)
    fail = np.zeros(size, dtype=np.int8)
    active = np.arange(size)
    for _ in range(MAX_ITER):
        if active.size == 0:
            break
        g, nn = gam[active], n[active]
        with np.errstate(invalid="ignore", divide="ignore"):
            th = theta_of(g, length[active], target[active])
            tho = fits.c_theta(nn) * th
            n_new = np.tan(tho)
        g_new = fits.gamma(n_new)
        bad_pivot = ~(th <= _HALF_PI)  # bar at or below the pivot (also catches NaN)
        bad_angle = ~bad_pivot & ~(tho < _THETA_O_MAX)
        done = (np.abs(g_new - g) <= GAMMA_TOL) & (np.abs(n_new - nn) <= GAMMA_TOL * (1.0 + np.abs(n_new)))
        gam[active], n[active] = g_new, n_new
        converged[active[done]] = True
        fail[active[bad_pivot]] = _FAIL_BELOW_PIVOT
        fail[active[bad_angle]] = _FAIL_END_ANGLE
        active = active[~(done | bad_pivot | bad_angle)]
    with np.errstate(invalid="ignore"):
        theta = theta_of(gam, length, target)
        theta_o = fits.c_theta(n) * theta
    return StemState(theta, theta_o, n, gam, converged & (fail == 0), fail)


def _theta_from_height(g: FloatArray, length: FloatArray, height: FloatArray) -> FloatArray:
    """Eq. 2: Theta_1 = pi/2 - asin((h - b) / (gamma l)), b = (1 - gamma) l (Eq. 3)."""
    return _HALF_PI - np.arcsin((height - (1.0 - g) * length) / (g * length))


def _theta_from_tip_x(g: FloatArray, length: FloatArray, tip_x: FloatArray) -> FloatArray:
    """Eq. 4 inverted: x_1 = gamma l sin Theta_1 (the bar's position relative to the stem base)."""
    return np.arcsin(np.minimum(tip_x / (g * length), 1.0))


def _iterate_follower(theta: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Stem i > 1 with Theta_i fixed by Eq. 6: iterate n = tan(c_theta(n) Theta_i) from n = 0."""
    n = np.zeros_like(theta)
    converged = np.zeros(theta.shape, dtype=bool)
    active = np.arange(theta.shape[0])
    for _ in range(MAX_ITER):
        if active.size == 0:
            break
        nn = n[active]
        n_new = np.tan(fits.c_theta(nn) * theta[active])
        done = np.abs(n_new - nn) <= GAMMA_TOL * (1.0 + np.abs(n_new))
        n[active] = n_new
        converged[active[done]] = True
        active = active[~done]
    return n, fits.c_theta(n) * theta, converged


@dataclass(frozen=True)
class Geometry:
    """Everything at the first stem's maximum deflection that does not depend on EI: per-stem arrays
    (rows, S) NaN-padded, and the forces divided by K (1/mm)."""

    u: NDArray[np.int64]
    theta: FloatArray
    theta_o: FloatArray
    gamma: FloatArray
    n: FloatArray
    x: FloatArray
    d: FloatArray
    phi: FloatArray
    force_over_k: FloatArray  # |F_{i,i-1}| / K, column 0 = F_peak / K
    converged: NDArray[np.bool_]
    fail: NDArray[np.int8]
    too_long: NDArray[np.bool_]


def chain_geometry(
    length: FloatArray,
    spacing: FloatArray,
    beams_cap: NDArray[np.int64],
    first: StemState,
    force_direction: str,
) -> Geometry:
    """Eqs. 4-6 down the chain while x_i > s (and i < t), then Eqs. 11, 14, 15 back up, divided by K.

    `beams_cap` is t, or MAX_STEMS + 1 when unknown. `first` is stem 1's converged state.
    """
    rows = length.shape[0]
    cols_theta = [first.theta]
    cols_theta_o = [first.theta_o]
    cols_n = [first.n]
    cols_gamma = [first.gamma]
    x1 = first.gamma * length * np.sin(first.theta)
    h1 = first.gamma * length * np.cos(first.theta)  # gamma l sin(beta): tip height above the pivot
    cols_x, cols_h, cols_d = [x1], [h1], [x1 - spacing]
    converged = first.converged.copy()
    u = np.ones(rows, dtype=np.int64)
    u[first.fail != 0] = 0
    too_long = np.zeros(rows, dtype=bool)
    in_chain = first.fail == 0
    j = 1  # number of stems so far
    while True:
        with np.errstate(invalid="ignore"):
            cont = in_chain & (cols_d[-1] > 0.0) & (beams_cap > j)
        if not cont.any():
            break
        if j >= MAX_STEMS:
            too_long |= cont
            break
        idx = np.nonzero(cont)[0]
        th = np.arctan2(cols_d[-1][idx], cols_h[-1][idx])  # Eq. 6
        n_i, tho_i, conv_i = _iterate_follower(th)
        g_i = fits.gamma(n_i)
        x_i = g_i * length[idx] * np.sin(th)
        h_i = g_i * length[idx] * np.cos(th)
        for cols, vals in (
            (cols_theta, th),
            (cols_theta_o, tho_i),
            (cols_n, n_i),
            (cols_gamma, g_i),
            (cols_x, x_i),
            (cols_h, h_i),
            (cols_d, x_i - spacing[idx]),
        ):
            col = np.full(rows, np.nan)
            col[idx] = vals
            cols.append(col)
        converged[idx] &= conv_i
        u[idx] = j + 1
        in_chain = cont
        j += 1

    theta, theta_o, n = np.column_stack(cols_theta), np.column_stack(cols_theta_o), np.column_stack(cols_n)
    gamma, x, hh, d = (np.column_stack(c) for c in (cols_gamma, cols_x, cols_h, cols_d))
    # directions of F_{i,i-1} from the vertical: column 0 the bar (perpendicular to stem 1's end)
    phi = np.full_like(theta, np.nan)
    phi[:, 0] = _HALF_PI - theta_o[:, 0]
    if theta.shape[1] > 1:
        prev, this = theta_o[:, :-1], theta_o[:, 1:]
        if force_direction == "beam_i":
            phi[:, 1:] = _HALF_PI - prev
        elif force_direction == "beam_next":
            phi[:, 1:] = _HALF_PI - this
        else:
            phi[:, 1:] = _HALF_PI - 0.5 * (prev + this)
    # moment arms about stem i's pivot: of F_{i,i-1} (applied at stem i-1's tip / the bar) ...
    arm_in = np.empty_like(theta)
    arm_in[:, 0] = np.cos(phi[:, 0]) * x[:, 0] + np.sin(phi[:, 0]) * hh[:, 0]
    arm_in[:, 1:] = np.cos(phi[:, 1:]) * d[:, :-1] + np.sin(phi[:, 1:]) * hh[:, :-1]
    # ... and of the reaction of F_{i+1,i} at stem i's own tip
    arm_out = np.cos(phi[:, 1:]) * x[:, :-1] + np.sin(phi[:, 1:]) * hh[:, :-1]
    f = np.full_like(theta, np.nan)
    stems = theta.shape[1]
    ahead = np.zeros(rows)
    for col in range(stems - 1, -1, -1):
        present = u > col
        if col < stems - 1:
            has_next = u > col + 1
            ahead = np.where(has_next, f[:, col + 1] * np.where(has_next, arm_out[:, col], 0.0), 0.0)
        f[:, col] = np.where(present, (theta[:, col] + ahead) / arm_in[:, col], np.nan)
    return Geometry(u, theta, theta_o, gamma, n, x, d, phi, f, converged, first.fail, too_long)


def _as_float(name: str, value: ArrayLike) -> FloatArray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number or an array of numbers, got {value!r}") from None


def _first_errors(checks: list[tuple[NDArray[np.bool_], Callable[[int], str]]], size: int) -> list[str]:
    """Per row, the message of the first failed check ('' when all pass)."""
    out = [""] * size
    for bad, message in checks:
        for i in np.nonzero(bad)[0]:
            if not out[i]:
                out[i] = message(int(i))
    return out


def solve(
    length_mm: ArrayLike,
    height_mm: ArrayLike,
    spacing_mm: ArrayLike,
    *,
    beams: ArrayLike | None = None,
    ei_nmm2: ArrayLike | None = None,
    f_peak_n: ArrayLike | None = None,
    fx_peak_n: ArrayLike | None = None,
    force_direction: str = "beam_i",
    height_factor: ArrayLike = 1.0,
    errors: str = "raise",
) -> SolveResult:
    """Solve N configurations (arguments broadcast together; results are 1-D of length N).

    length_mm l, height_mm h (bar height; the model uses h * height_factor), spacing_mm s, beams t
    (None, 0 or NaN: a row long enough), and exactly one of ei_nmm2 (N*mm^2), f_peak_n (total force on
    the bar, N) or fx_peak_n (its horizontal component, N). force_direction: Table 3 assumption for the
    force between stems i and i+1: perpendicular to stem i's end ("beam_i", the paper's default), to
    stem i+1's end ("beam_next"), or to their mean. errors="raise": the first invalid row raises
    ValueError naming the parameter and the row; errors="mark": invalid rows get NaN and `error` text.
    """
    if force_direction not in FORCE_DIRECTIONS:
        raise ValueError(f"force_direction must be one of {FORCE_DIRECTIONS}, got {force_direction!r}")
    if errors not in ("raise", "mark"):
        raise ValueError(f"errors must be 'raise' or 'mark', got {errors!r}")
    loads = {"ei_nmm2": ei_nmm2, "f_peak_n": f_peak_n, "fx_peak_n": fx_peak_n}
    given = [k for k, v in loads.items() if v is not None]
    if len(given) != 1:
        raise ValueError(f"give exactly one of ei_nmm2, f_peak_n, fx_peak_n (got {given or 'none'})")
    load_name = given[0]
    arrays = {
        "length_mm": _as_float("length_mm", length_mm),
        "height_mm": _as_float("height_mm", height_mm),
        "spacing_mm": _as_float("spacing_mm", spacing_mm),
        "beams": _as_float("beams", np.nan if beams is None else beams),
        "height_factor": _as_float("height_factor", height_factor),
        load_name: _as_float(load_name, loads[load_name]),
    }
    try:
        flat = [np.array(a, dtype=float).ravel() for a in np.broadcast_arrays(*arrays.values())]
    except ValueError:
        shapes = ", ".join(f"{k}{np.shape(v)}" for k, v in arrays.items())
        raise ValueError(f"arguments do not broadcast together: {shapes}") from None
    length, height, spacing, t_raw, hf, load = flat
    size = length.shape[0]
    h_eff = height * hf

    def bad(a: FloatArray) -> NDArray[np.bool_]:
        return ~(np.isfinite(a) & (a > 0))

    def v(x: float) -> str:
        return f"{x:g}"

    with np.errstate(invalid="ignore"):
        t_unknown = np.isnan(t_raw) | (t_raw == 0)
        t_bad = ~t_unknown & ~((t_raw >= 1) & (t_raw == np.floor(t_raw)) & np.isfinite(t_raw))
        msgs = _first_errors(
            [
                (
                    bad(length),
                    lambda i: f"length_mm must be a positive finite number (length_mm={v(length[i])})",
                ),
                (
                    bad(height),
                    lambda i: f"height_mm must be a positive finite number (height_mm={v(height[i])})",
                ),
                (
                    bad(spacing),
                    lambda i: f"spacing_mm must be a positive finite number (spacing_mm={v(spacing[i])})",
                ),
                (
                    bad(hf),
                    lambda i: f"height_factor must be a positive finite number (height_factor={v(hf[i])})",
                ),
                (
                    t_bad,
                    lambda i: f"beams must be a whole number >= 1 (or empty / 0: unknown), got {v(t_raw[i])}",
                ),
                (
                    bad(load),
                    lambda i: f"{load_name} must be a positive finite number ({load_name}={v(load[i])})",
                ),
                (
                    ~(h_eff < length),
                    lambda i: (
                        f"height_mm must be below length_mm (height_mm={v(height[i])}"
                        + (f" x height_factor {v(hf[i])}" if hf[i] != 1 else "")
                        + f", length_mm={v(length[i])})"
                    ),
                ),
            ],
            size,
        )
    ok = np.array([not m for m in msgs], dtype=bool)
    _raise_first(msgs, errors)
    beams_int = np.where(t_unknown | ~ok, 0, np.nan_to_num(t_raw)).astype(np.int64)

    idx = np.nonzero(ok)[0]
    first = _iterate_first_stem(length[idx], h_eff[idx], _theta_from_height)
    cap = np.where(beams_int[idx] > 0, beams_int[idx], MAX_STEMS + 1)
    geo = chain_geometry(length[idx], spacing[idx], cap, first, force_direction)
    for k, i in enumerate(idx):
        if geo.fail[k] == _FAIL_BELOW_PIVOT:
            msgs[i] = (
                f"height_mm={v(h_eff[i])} is at or below the PRBM pivot (1 - gamma) * length_mm "
                f"= {v((1 - first.gamma[k]) * length[i])}: no solution"
            )
        elif geo.fail[k] == _FAIL_END_ANGLE:
            msgs[i] = (
                f"height_mm={v(h_eff[i])} is too low for length_mm={v(length[i])}: the stem end would "
                "turn past 90 deg (deflection outside the PRBM)"
            )
        elif geo.too_long[k]:
            msgs[i] = f"spacing_mm={v(spacing[i])} is too small: more than {MAX_STEMS} stems in contact"
    _raise_first(msgs, errors)
    return _assemble(
        length, height, spacing, hf, h_eff, beams_int, load_name, load, idx, geo, msgs, force_direction
    )


def _raise_first(msgs: list[str], errors: str) -> None:
    if errors == "raise":
        for i, m in enumerate(msgs):
            if m:
                raise ValueError(f"row {i}: {m}" if len(msgs) > 1 else m)


def _assemble(
    length: FloatArray,
    height: FloatArray,
    spacing: FloatArray,
    hf: FloatArray,
    h_eff: FloatArray,
    beams_int: NDArray[np.int64],
    load_name: str,
    load: FloatArray,
    idx: NDArray[np.intp],
    geo: Geometry,
    msgs: list[str],
    force_direction: str,
) -> SolveResult:
    size = length.shape[0]
    good = np.array([not msgs[i] for i in idx], dtype=bool)
    stems = max(1, int(geo.u[good].max()) if good.any() else 1)

    def per_stem(a: FloatArray) -> FloatArray:
        out = np.full((size, stems), np.nan)
        out[idx[good]] = a[good, :stems]
        return out

    def per_row(a: FloatArray, fill: float = np.nan) -> FloatArray:
        out = np.full(size, fill, dtype=np.result_type(a, type(fill)))
        out[idx[good]] = a[good]
        return out

    f1 = geo.force_over_k[:, 0]
    sin_phi10 = np.sin(geo.phi[:, 0])
    l_i = length[idx]
    g1, kt1 = geo.gamma[:, 0], fits.k_theta(geo.n[:, 0])
    x = load[idx]
    with np.errstate(invalid="ignore", divide="ignore"):
        if load_name == "ei_nmm2":
            k = g1 * kt1 * x / l_i
        elif load_name == "f_peak_n":
            k = x / f1
        else:
            k = x / sin_phi10 / f1
        f_peak = k * f1
        fx_peak = f_peak * sin_phi10
        ei = k * l_i / (g1 * kt1)

    flags = np.zeros(len(idx), dtype=np.uint32)
    with np.errstate(invalid="ignore"):
        n_present = ~np.isnan(geo.n)
        conditions = {
            Flag.DEFLECTION_OVER_50_DEG: geo.theta[:, 0] > DEFLECTION_LIMIT_RAD,
            Flag.HEIGHT_RATIO_OVER_0_9: h_eff[idx] / l_i > HEIGHT_RATIO_LIMIT,
            Flag.N_OUTSIDE_FIT: (n_present & ~fits.n_in_fit_range(np.nan_to_num(geo.n))).any(axis=1),
            Flag.NO_CONTACT: ~(geo.d[:, 0] > 0),
            Flag.NOT_CONVERGED: ~geo.converged,
        }
        for flag, condition in conditions.items():
            flags[condition] |= np.uint32(flag)

    u = per_row(geo.u, 0).astype(np.int64)
    m = np.where((beams_int > 0) & (u > 0), beams_int + 1 - u, -1).astype(np.int64)
    width = max([1, *(len(msg) for msg in msgs)])
    return SolveResult(
        length_mm=length,
        height_mm=height,
        spacing_mm=spacing,
        beams=beams_int,
        height_factor=hf,
        force_direction=force_direction,
        u=u,
        m=m,
        k_nmm=per_row(k),
        f_peak_n=per_row(f_peak),
        fx_peak_n=per_row(fx_peak),
        ei_nmm2=per_row(ei),
        flags=per_row(flags, 0).astype(np.uint32),
        error=np.array(msgs, dtype=f"<U{width}"),
        theta_rad=per_stem(geo.theta),
        theta_o_rad=per_stem(geo.theta_o),
        gamma=per_stem(geo.gamma),
        n=per_stem(geo.n),
        x_mm=per_stem(geo.x),
        d_mm=per_stem(geo.d),
        phi_rad=per_stem(geo.phi),
        contact_force_n=per_stem(geo.force_over_k * k[:, None]),
    )
