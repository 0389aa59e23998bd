"""Exact mode: a shipped table of the reference model's dimensionless first-stem peaks, inverted in µs.

Why: the reference (`hifi_row`) takes about a second per configuration; for a fixed geometry its peak
force scales exactly with EI / l^2, so Fx_peak * l^2 / EI = fx_hat(h/l, s/l) (for a row of `stems`
stems) tabulated once gives EI = Fx_peak * l^2 / fx_hat for any l and EI. Interpolation is monotone
cubic (PCHIP) in ln s/l, then in h/l, on ln fx_hat (the sequence scipy's RegularGridInterpolator
uses, evaluated for all points at once, see `_pchip_2d`); a configuration outside
the table (or with fewer stems than the chain the table saw at its first peak) is flagged
`outside_hifi_table` and not solved, never extrapolated.

The shipped table's nodes are the paper's validation grid (h/l 0.50..0.88, s 2..40 mm at l = 180 mm,
8 stems) with a node between each pair: 19 x 19. Regenerate it (361 reference runs, about 3 min on
2 cores):
    python -m stemflex.solver.exact_table --out solver/data/hifi_table.npz --workers 2
or, from a saved reference grid (e.g. the one `stemflex validate --save-grid` writes), in a second:
    python -m stemflex.solver.exact_table --out table.npz --from-grid grid.npz
`--wide` uses a wider 10 x 10 grid (h/l 0.48..0.92, s/l 0.0095..0.24).
"""

from __future__ import annotations

import argparse
import functools
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import PchipInterpolator, RegularGridInterpolator
from stemflex.solver.errors import ERROR_MODES, check_inputs, raise_first
from stemflex.solver.flags import Flag
from stemflex.solver.result import SolveResult

Array = NDArray[np.float64]

TABLE_FILE = "hifi_table.npz"
# the paper's validation grid (h/l 0.50..0.88, s 2..40 mm at l = 180 mm) with a node between each pair
TABLE_HEIGHT_RATIOS: Array = np.linspace(0.50, 0.88, 19)
TABLE_SPACING_RATIOS: Array = np.linspace(2.0, 40.0, 19) / 180.0
WIDE_HEIGHT_RATIOS: Array = np.round(np.linspace(0.48, 0.92, 10), 4)
WIDE_SPACING_RATIOS: Array = np.geomspace(0.0095, 0.24, 10)
TABLE_STEMS = 8
INTERPOLATION = "pchip"  # monotone cubic: 1.1 % max off-grid error vs 1.3 % cubic, 2.8 % linear


@dataclass(frozen=True)
class ExactTable:
    """Dimensionless first-stem peaks on a (h/l, s/l) grid for a row of `stems` stems."""

    height_ratios: Array
    spacing_ratios: Array
    stems: int
    segments: int
    fx_peak_hat: Array  # (n_h, n_s) Fx_peak l^2 / EI
    f_peak_hat: Array  # (n_h, n_s) F_peak l^2 / EI
    in_contact: NDArray[np.int64]  # (n_h, n_s) stems in the chain at the first peak
    method: str = INTERPOLATION
    curve: str = "spline"  # the reference's contact surface (hifi_beam.CURVES)

    @functools.cached_property
    def _interp(self) -> tuple[RegularGridInterpolator, RegularGridInterpolator]:
        axes = (self.height_ratios, np.log(self.spacing_ratios))
        return (
            RegularGridInterpolator(axes, np.log(self.fx_peak_hat), method=self.method),
            RegularGridInterpolator(axes, np.log(self.f_peak_hat), method=self.method),
        )

    def _log_peaks(self, h: Array, log_s: Array) -> tuple[Array, Array]:
        """ln fx_hat and ln f_hat at points inside the table."""
        if self.method != "pchip":
            ifx, if_ = self._interp
            pts = np.column_stack([h, log_s])
            return ifx(pts), if_(pts)
        rows_fx, rows_f = self._rows
        hs = self.height_ratios
        return _pchip_2d(hs, rows_fx, h, log_s), _pchip_2d(hs, rows_f, h, log_s)

    @functools.cached_property
    def _rows(self) -> tuple[PchipInterpolator, PchipInterpolator]:
        """PCHIP along ln s/l of every table row, for ln fx_hat and ln f_hat."""
        log_s = np.log(self.spacing_ratios)
        return (
            PchipInterpolator(log_s, np.log(self.fx_peak_hat), axis=1),
            PchipInterpolator(log_s, np.log(self.f_peak_hat), axis=1),
        )

    def inside(self, height_ratio: Array, spacing_ratio: Array) -> NDArray[np.bool_]:
        h, s = np.asarray(height_ratio, float), np.asarray(spacing_ratio, float)
        return (
            (h >= self.height_ratios[0])
            & (h <= self.height_ratios[-1])
            & (s >= self.spacing_ratios[0])
            & (s <= self.spacing_ratios[-1])
        )

    def peaks_hat(
        self, height_ratio: ArrayLike, spacing_ratio: ArrayLike
    ) -> tuple[Array, Array, NDArray[np.int64]]:
        """(fx_hat, f_hat, chain length) at the points; NaN / 0 outside the table."""
        h = np.asarray(height_ratio, float).ravel()
        s = np.asarray(spacing_ratio, float).ravel()
        ok = self.inside(h, s)
        fx = np.full(h.shape, np.nan)
        f = np.full(h.shape, np.nan)
        u = np.zeros(h.shape, dtype=np.int64)
        if ok.any():
            lfx, lf = self._log_peaks(h[ok], np.log(s[ok]))
            fx[ok] = np.exp(lfx)
            f[ok] = np.exp(lf)
            # the chain length of the nearest grid point, and the largest of the surrounding cell
            ih = np.clip(np.searchsorted(self.height_ratios, h[ok]), 1, self.height_ratios.size - 1)
            js = np.clip(np.searchsorted(self.spacing_ratios, s[ok]), 1, self.spacing_ratios.size - 1)
            cell = np.maximum.reduce(
                [self.in_contact[ih - a, js - b] for a in (0, 1) for b in (0, 1)]
            )
            u[ok] = cell
        return fx, f, u

    def save(self, path: Path) -> None:
        np.savez_compressed(
            path,
            height_ratios=self.height_ratios,
            spacing_ratios=self.spacing_ratios,
            stems=self.stems,
            segments=self.segments,
            fx_peak_hat=self.fx_peak_hat,
            f_peak_hat=self.f_peak_hat,
            in_contact=self.in_contact,
            curve=self.curve,
        )

    @classmethod
    def load(cls, path: Path | None = None, method: str = INTERPOLATION) -> ExactTable:
        if path is None:
            with resources.as_file(resources.files("stemflex.solver") / "data" / TABLE_FILE) as p:
                return cls.load(Path(p), method)
        with np.load(path) as d:
            return cls(
                height_ratios=d["height_ratios"],
                spacing_ratios=d["spacing_ratios"],
                stems=int(d["stems"]),
                segments=int(d["segments"]),
                fx_peak_hat=d["fx_peak_hat"],
                f_peak_hat=d["f_peak_hat"],
                in_contact=d["in_contact"].astype(np.int64),
                method=method,
                curve=str(d["curve"]) if "curve" in d else "blend",
            )


def _pchip_2d(xa: Array, rows: PchipInterpolator, a: Array, b: Array, chunk: int = 4096) -> Array:
    """Tensor PCHIP on a grid at points (a, b): `rows` (PCHIP along b of every row at xa), then along
    a through those values, point by point. Same result as RegularGridInterpolator(method="pchip"),
    whose second pass is a Python loop over the points (0.4-0.6 ms each on a 19 x 19 table); here the
    second pass is one PchipInterpolator over all points' columns, its local cubics read per point."""
    out = np.empty(a.size)
    for lo in range(0, a.size, chunk):
        sl = slice(lo, lo + chunk)
        cols = rows(b[sl])  # (len(xa), m)
        c = PchipInterpolator(xa, cols, axis=0).c  # (4, len(xa) - 1, m)
        i = np.clip(np.searchsorted(xa, a[sl]) - 1, 0, xa.size - 2)
        t = a[sl] - xa[i]
        k = np.arange(t.size)
        out[sl] = ((c[0, i, k] * t + c[1, i, k]) * t + c[2, i, k]) * t + c[3, i, k]
    return out


@functools.cache
def shipped_table() -> ExactTable:
    return ExactTable.load()


def build_table(
    height_ratios: Array = TABLE_HEIGHT_RATIOS,
    spacing_ratios: Array = TABLE_SPACING_RATIOS,
    stems: int = TABLE_STEMS,
    *,
    segments: int | None = None,
    workers: int = 1,
) -> ExactTable:
    """Run the reference model at every table node (see `validation.grid_peaks`)."""
    from stemflex.solver.hifi_row import DEFAULT_SEGMENTS
    from stemflex.solver.validation import grid_peaks

    n_seg = segments or DEFAULT_SEGMENTS
    g = grid_peaks(height_ratios, spacing_ratios, stems, segments=n_seg, workers=workers)
    if g.failed.any():
        bad = [(float(height_ratios[i]), float(spacing_ratios[j])) for i, j in np.argwhere(g.failed)]
        raise RuntimeError(f"reference runs failed at (h/l, s/l) = {bad}")
    return ExactTable(
        g.height_ratios,
        g.spacing_ratios,
        stems,
        g.segments,
        g.fx_peak_hat,
        g.f_peak_hat,
        g.in_contact,
        curve=g.curve,
    )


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
    table: ExactTable | None = None,
) -> SolveResult:
    """Exact mode with the arguments of `prbm.solve` (force_direction is ignored: the reference model
    resolves the contact forces itself). Peaks are the first stem's; u is the reference's chain at that
    peak, m = t + 1 - u. Per-stem PRBM quantities are NaN. Rows outside the table, or with fewer stems
    than the table's chain, or a chain that fills the table's whole row while the real row may be longer,
    get the flag `outside_hifi_table` and an error (NaN results)."""
    if errors not in ERROR_MODES:
        raise ValueError(f"errors must be 'raise' or 'mark', got {errors!r}")
    tab = shipped_table() if table is None else table
    inp = check_inputs(
        length_mm,
        height_mm,
        spacing_mm,
        beams,
        height_factor,
        {"ei_nmm2": ei_nmm2, "f_peak_n": f_peak_n, "fx_peak_n": fx_peak_n},
    )
    msgs = dict(inp.messages)
    raise_first(msgs, inp.size, errors)
    n = inp.size
    length = inp.length_mm
    h_ratio = inp.height_eff_mm / length
    s_ratio = inp.spacing_mm / length
    fx_hat, f_hat, u = tab.peaks_hat(h_ratio, s_ratio)
    t = inp.beams
    flags = np.zeros(n, dtype=np.uint32)
    outside = ~np.isfinite(fx_hat)
    short_row = (t > 0) & (u > t)
    long_row = ((t == 0) | (t > tab.stems)) & (u >= tab.stems)
    off = (outside | short_row | long_row) & ~np.isin(np.arange(n), list(msgs))
    for i in np.nonzero(off)[0]:
        if outside[i]:
            why = (
                f"outside the hifi table: h/l = {h_ratio[i]:.4g} (table {tab.height_ratios[0]:g}.."
                f"{tab.height_ratios[-1]:g}), s/l = {s_ratio[i]:.4g} (table {tab.spacing_ratios[0]:.4g}.."
                f"{tab.spacing_ratios[-1]:.4g})"
            )
        elif short_row[i]:
            why = f"outside the hifi table: {int(t[i])} stems, its first peak has {int(u[i])} in contact"
        else:
            why = f"outside the hifi table: the chain fills its {tab.stems} stems, a longer row may differ"
        msgs[int(i)] = why
    flags[off] = int(Flag.OUTSIDE_HIFI_TABLE)
    raise_first(msgs, n, errors)
    scale = np.full(n, np.nan)  # EI / l^2
    if inp.load_name == "ei_nmm2":
        scale = inp.load / length**2
    elif inp.load_name == "fx_peak_n":
        scale = inp.load / fx_hat
    else:
        scale = inp.load / f_hat
    bad = np.zeros(n, dtype=bool)
    bad[list(msgs)] = True
    scale = np.where(bad, np.nan, scale)
    u_out = np.where(bad, 0, u).astype(np.int64)
    m = np.where((t > 0) & ~bad, t + 1 - u_out, -1).astype(np.int64)
    nan_col = np.full((n, 1), np.nan)
    error = np.array([msgs.get(i, "") for i in range(n)], dtype=np.str_)
    return SolveResult(
        length_mm=length,
        height_mm=inp.height_mm,
        spacing_mm=inp.spacing_mm,
        beams=t.astype(np.int64),
        height_factor=inp.height_factor,
        force_direction=force_direction,
        u=u_out,
        m=m,
        k_nmm=np.full(n, np.nan),
        f_peak_n=f_hat * scale,
        fx_peak_n=fx_hat * scale,
        ei_nmm2=scale * length**2,
        flags=flags,
        error=error,
        theta_rad=nan_col.copy(),
        theta_o_rad=nan_col.copy(),
        gamma=nan_col.copy(),
        n=nan_col.copy(),
        x_mm=nan_col.copy(),
        d_mm=nan_col.copy(),
        contact_force_n=nan_col.copy(),
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="regenerate the exact-mode table of the reference model")
    parser.add_argument("--out", type=Path, required=True, help="output .npz (solver/data/hifi_table.npz)")
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--wide", action="store_true", help="the wider grid (h/l 0.48..0.92)")
    parser.add_argument("--from-grid", type=Path, metavar="GRID.npz", help="reuse saved reference peaks")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    if args.from_grid is not None:
        with np.load(args.from_grid) as d:
            table = ExactTable(
                d["height_ratios"],
                d["spacing_ratios"],
                int(d["stems"]),
                int(d["segments"]),
                d["fx_peak_hat"],
                d["f_peak_hat"],
                d["in_contact"].astype(np.int64),
                curve=str(d["curve"]) if "curve" in d else "blend",
            )
    elif args.wide:
        table = build_table(WIDE_HEIGHT_RATIOS, WIDE_SPACING_RATIOS, workers=args.workers)
    else:
        table = build_table(workers=args.workers)
    table.save(args.out)
    source = f"from {args.from_grid}" if args.from_grid is not None else "reference runs"
    print(f"{table.fx_peak_hat.size} nodes ({source}) in {time.perf_counter() - t0:.1f} s -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
