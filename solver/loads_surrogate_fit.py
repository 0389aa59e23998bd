"""Fit the loads' correction across geometries (`loads_surrogate`) to kept ratios, and say how well.

Why apart: the daemon only reads the coefficients; fitting them is a build step, run when more
ratios are kept or the reference changes (`loads_exact.REFERENCE_VERSION`):

    python -m stemflex.solver.loads_surrogate_fit RATIOS.json [...] -o solver/data/loads_surrogate.json
        [--draw N --stems 2,3,4 --seed S]   (first N more nodes, run here, added to the first file)

The ratio files are `loads_store`'s (a daemon's data folder, a replay's output folder). Per kind
(the lone stem, rows of 2-4 stems, longer rows) ln C of fx and of f is a least-squares polynomial
of the node's variables scaled to [-1, 1] over their box; the degree is the one whose held-out
error is least, each fold leaving out whole geometries (a new plot's geometry is never among the
fitted ones). The held-out errors of the chosen degree are printed and kept in the document
(docs/hifi.md quotes them).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from stemflex.solver import loads_exact
from stemflex.solver.hifi_row import RowSolveError
from stemflex.solver.loads_exact import LoadedPeak, RatioKey
from stemflex.solver.loads_store import document as ratios_document
from stemflex.solver.loads_store import read_ratios
from stemflex.solver.loads_surrogate import design, monomials, node_variables

DEGREES = {"lone": (3, 4, 5), "short": (2, 3), "row": (2, 3, 4)}
FOLDS = 10


def _table(ratios: dict[RatioKey, LoadedPeak], kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    """The variables, ln fx, ln f and the geometry (h, s, t) of every node of ``kind`` (segments of
    the loads' runs only)."""
    rows, fx, f, groups = [], [], [], []
    for key, r in ratios.items():
        h, s, t, w, q, mu, segments = key
        if segments != loads_exact.RATIO_SEGMENTS:
            continue
        k, v = node_variables(h, s, t, w, q, mu)
        if k == kind:
            rows.append(v)
            fx.append(np.log(r.fx_ratio))
            f.append(np.log(r.f_ratio))
            groups.append((h, s, t))
    return np.array(rows, float), np.array(fx), np.array(f), groups


def _held_out(x: np.ndarray, y: np.ndarray, groups: list, degree: int) -> np.ndarray:
    """ln-ratio errors of each node predicted by a fit without its geometry (FOLDS folds)."""
    names = sorted(set(groups))
    order = np.random.default_rng(0).permutation(len(names))
    fold_of = {names[i]: n % FOLDS for n, i in enumerate(order)}
    fold = np.array([fold_of[g] for g in groups])
    a = design(x, monomials(x.shape[1], degree))
    err = np.empty_like(y)
    for k in range(FOLDS):
        test = fold == k
        coef, *_ = np.linalg.lstsq(a[~test], y[~test], rcond=None)
        err[test] = a[test] @ coef - y[test]
    return err


Table = tuple[np.ndarray, np.ndarray, np.ndarray, list]  # `_table`'s variables, ln fx, ln f, geometries


def _box(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The variables' box (low, high) and its centre and half widths (the scaling to [-1, 1])."""
    low, high = x.min(axis=0), x.max(axis=0)
    return low, high, (low + high) / 2.0, np.maximum((high - low) / 2.0, 1e-12)


def coefficients(ratios: dict[RatioKey, LoadedPeak], kind: str, degree: int) -> dict:
    """The least-squares polynomial of one kind at one degree over all its nodes: what is shipped."""
    return _coefficients(_table(ratios, kind), degree)


def _coefficients(table: Table, degree: int) -> dict:
    x, fx, f, groups = table
    low, high, centre, half = _box(x)
    powers = monomials(x.shape[1], degree)
    a = design((x - centre) / half, powers)
    ln_fx = np.linalg.lstsq(a, fx, rcond=None)[0]
    ln_f = np.linalg.lstsq(a, f, rcond=None)[0]
    return {"degree": degree, "powers": [list(p) for p in powers], "centre": centre.tolist(),
            "half": half.tolist(), "low": low.tolist(), "high": high.tolist(),
            "stems": sorted({int(g[2]) for g in groups}),
            "ln_fx": ln_fx.tolist(), "ln_f": ln_f.tolist()}  # fmt: skip


def fit_kind(ratios: dict[RatioKey, LoadedPeak], kind: str) -> dict | None:
    """One kind's coefficients, box and held-out figures; None without enough nodes."""
    table = _table(ratios, kind)
    x, fx, f, groups = table
    if x.shape[0] < 50:
        return None
    _low, _high, centre, half = _box(x)
    xs = (x - centre) / half
    best = None
    for degree in DEGREES[kind]:
        if len(monomials(x.shape[1], degree)) * 3 > x.shape[0]:
            continue
        err = np.abs(np.expm1(_held_out(xs, fx, groups, degree)))  # fx: what the load cell measures
        if best is None or np.percentile(err, 90) < np.percentile(best[1], 90):
            best = (degree, err)
    assert best is not None
    degree, err = best
    err_f = np.abs(np.expm1(_held_out(xs, f, groups, degree)))
    checked = _checked(x, kind)  # where the daemon stands in for a node (`loads_exact._stand_in`)
    return {
        **_coefficients(table, degree),
        "nodes": int(x.shape[0]), "geometries": len(set(groups)),
        "held_out": _figures(err), "held_out_f": _figures(err_f),
        "held_out_checked": _figures(err[checked]), "held_out_f_checked": _figures(err_f[checked]),
    }  # fmt: skip


def _checked(x: np.ndarray, kind: str) -> np.ndarray:
    """The nodes inside the loads' checked range (w, q, mu: `loads_exact.CHECKED_*`)."""
    w, q, mu = (x[:, i] for i in ((1, 2, 3) if kind == "lone" else (3, 4, 5)))
    c = loads_exact
    return (w <= c.CHECKED_HEAD + 1e-9) & (q <= c.CHECKED_STEM + 1e-9) & (mu <= c.CHECKED_MU + 1e-9)


def _figures(err: np.ndarray) -> dict[str, float]:
    return {"median": float(np.median(err)), "p90": float(np.percentile(err, 90)),
            "p99": float(np.percentile(err, 99)), "max": float(err.max())}  # fmt: skip


def document(ratios: dict[RatioKey, LoadedPeak]) -> dict:
    """The coefficients document `loads_surrogate.parse` reads."""
    fits = {kind: got for kind in DEGREES if (got := fit_kind(ratios, kind)) is not None}
    return {"format": 1, "reference": loads_exact.REFERENCE_VERSION, "segments": loads_exact.RATIO_SEGMENTS,
            "fits": fits}  # fmt: skip


def draw_nodes(count: int, stems: tuple[int, ...], seed: int) -> Iterator[tuple[RatioKey, LoadedPeak | str]]:
    """``count`` nodes drawn where the wheat field's rows lie (h/l 0.49-0.86, s/l 0.012-0.05
    log-uniform, ``stems`` stems, w and q on the correction's grid up to 1.4 and 0.6, mu 0-0.36), each
    with its two reference runs: (key, ratio) or (key, why the runs failed). For stem counts the
    field's replays did not meet."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        h = round(float(rng.uniform(0.49, 0.86)), 6)
        s = round(float(np.exp(rng.uniform(np.log(0.012), np.log(0.05)))), 6)
        t = int(rng.choice(stems))
        w = round(loads_exact.HEAD_STEP * int(rng.integers(0, 8)), 6)
        q = round(loads_exact.STEM_STEP * int(rng.integers(0, 4)), 6)
        key: RatioKey = (h, s, t, w, q, round(float(rng.uniform(0.0, 0.36)), 3), loads_exact.RATIO_SEGMENTS)
        try:
            yield key, loads_exact.compute_ratio(key)
        except (ValueError, RowSolveError) as exc:  # a buckled stem, a reference that cannot follow
            yield key, f"{type(exc).__name__}: {exc}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ratios", nargs="+", type=Path, help="ratio files (loads_store's layout)")
    ap.add_argument("-o", "--output", type=Path, required=True)
    ap.add_argument("--draw", type=int, default=0, metavar="N",
                    help="first draw N nodes (draw_nodes) and add them to the first ratio file")  # fmt: skip
    ap.add_argument("--stems", default="2,3,4", help="--draw: the stem counts, comma-separated")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    if args.draw:
        first = args.ratios[0]
        drawn = read_ratios(first) if first.exists() else {}
        for key, got in draw_nodes(args.draw, tuple(int(t) for t in args.stems.split(",")), args.seed):
            if isinstance(got, str):
                print(f"node {key}: {got}")
                continue
            drawn[key] = got
            first.write_text(json.dumps(ratios_document(drawn), indent=0) + "\n", encoding="utf-8")
    ratios: dict[RatioKey, LoadedPeak] = {}
    for path in args.ratios:
        ratios.update(read_ratios(path))
    doc = document(ratios)
    for kind, f in doc["fits"].items():
        print(f"{kind}: {f['nodes']} nodes of {f['geometries']} geometries, stems {f['stems']}, degree "
              f"{f['degree']}; held out |C error|:")  # fmt: skip
        for name in ("held_out", "held_out_f", "held_out_checked", "held_out_f_checked"):
            e = f[name]
            what = ("F " if "_f" in name else "Fx") + (", checked loads" if "checked" in name else ", all")
            print(f"  {what}: median {e['median']:.4%}, p90 {e['p90']:.4%}, p99 {e['p99']:.4%}, "
                  f"max {e['max']:.4%}")  # fmt: skip
    args.output.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
