"""Reference runs behind the exact-mode tables: per (h/l, s/l) node, rows of t = 1, 2, ... stems.

Why per node and t: the first peak of a row depends on how many stems it has until the row is longer
than the chain the front stem pushes. A run whose last stem is never touched during the whole first
cycle (by the chain, nor by the bar before the slip) is the same run as any longer row (the stems
beyond stand upright in every state of it, and the quasi-static frictionless path is fixed by the bar
position), so the runs of a node stop at the first such t ("saturated") and the longer rows take its
values; a node still growing at `max_stems` covers
rows up to that many stems only. Each run also gives the first cycle's trace Fx(x) from contact to
the slip (or fold), stored normalized for the whole-trace fit (`trace_fit`): cycle k of a row of t
stems is the first cycle of a row of t - k + 1 stems shifted by (k - 1) s, so these first cycles make
any row's whole trace. Dimensionless throughout: lengths / l, forces * l^2 / EI.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import PchipInterpolator
from stemflex.solver.hifi_row import DEFAULT_SEGMENTS, RowSolveError, RowTrace, run_row
from stemflex.solver.parallel import map_runs

# runs fn over items, results in the order of items (default: the solver's process pool with `jobs`)
MapRuns = Callable[[Callable[[Any], Any], list[Any]], list[Any]]

Array = NDArray[np.float64]

MAX_STEMS = 12
# the row lengths run at a node that still grows; the others are interpolated in t (below)
RUN_STEMS = (1, 2, 3, 4, 6, 8, 12)
TRACE_SAMPLES = 81  # per first cycle, uniform in travel from contact to the slip: steps of 0.004-0.01 l
MAX_STEP = 0.02  # the runs' largest bar step (l): traces between its states by PCHIP, 0.04 % rms vs 0.01


@dataclass(frozen=True)
class NodeJob:
    height: float  # h/l
    spacing: float  # s/l
    max_stems: int = MAX_STEMS
    segments: int = DEFAULT_SEGMENTS
    samples: int = TRACE_SAMPLES


@dataclass(frozen=True)
class NodeRuns:
    """Arrays (max_stems,) over t = 1..max_stems (index t - 1); NaN where a run failed.

    saturated: the t from which the values repeat (its run never touched its last stem; rows of t and
    more stems are the same), max_stems + 1 when the chain still grew at max_stems. trace: (max_stems,
    samples) Fx / fx_peak of the first cycle at travel y = end_y * j / (samples - 1).
    """

    fx_peak: Array
    f_peak: Array
    peak_y: Array
    end_y: Array
    in_contact: NDArray[np.int64]  # chain at the first peak
    chain_max: NDArray[np.int64]  # longest chain during the first cycle
    folded: NDArray[np.bool_]
    trace: Array
    saturated: int
    cpu_s: float
    computed: NDArray[np.bool_] | None = None  # (max_stems,) True where a run of t stems gave the values


def _chain_max(tr: RowTrace) -> int:
    """Longest contact chain from the front stem over the recorded states of the first cycle."""
    best = 1
    for front, contacts in zip(tr.front, tr.in_contact, strict=True):
        if front != 0:
            continue
        n = 1
        for c in contacts:
            if not c:
                break
            n += 1
        best = max(best, n)
    return best


def _resampled(tr: RowTrace, end: float, samples: int) -> Array:
    """The first cycle's Fx at `samples` uniform travels 0..end (PCHIP through the recorded states)."""
    x = np.asarray(tr.xb)
    fx = np.asarray(tr.fx)
    keep = x <= end + 1e-12
    x, fx = x[keep], fx[keep]
    x, first = np.unique(x, return_index=True)
    fx = fx[first]
    return PchipInterpolator(x, fx)(np.linspace(0.0, end, samples))


def node_runs(job: NodeJob) -> NodeRuns:
    """Rows of t = 1, 2, 3, 4, 6, 8, 12 stems at one node until saturated or max_stems (first cycle each).

    Row lengths between those run are exact where a run saturates (a run of t stems whose last stem is
    never touched is also the run of t - 1 stems), else interpolated in t: PCHIP of ln(Fx_peak / t)
    (dense rows push the chain as a bundle: the peak per stem changes by < 3 % from 1 to 12 stems),
    and linear in t for the other values and the normalized trace; `computed` says which."""
    t0 = time.process_time()
    n = job.max_stems
    fx = np.full(n, np.nan)
    f = np.full(n, np.nan)
    py = np.full(n, np.nan)
    ey = np.full(n, np.nan)
    u = np.zeros(n, dtype=np.int64)
    cm = np.zeros(n, dtype=np.int64)
    fold = np.zeros(n, dtype=bool)
    trace = np.full((n, job.samples), np.nan)
    computed = np.zeros(n, dtype=bool)
    saturated = n + 1
    plan = [t for t in RUN_STEMS if t < n] + [n]
    for t in plan:
        try:
            tr = run_row(job.height, job.spacing, t, segments=job.segments, first_only=True,
                         max_step=MAX_STEP)  # fmt: skip
        except RowSolveError:
            break
        k = t - 1
        fx[k], f[k], py[k] = tr.peak_fx[0], tr.peak_f[0], tr.peak_xb[0]
        ey[k] = tr.slip_xb[0]
        u[k] = tr.peak_in_contact[0]
        cm[k] = _chain_max(tr)
        fold[k] = 0 in tr.fold_slips
        trace[k] = _resampled(tr, ey[k], job.samples) / fx[k]
        computed[k] = True
        # stems touched: the chain's, and those the bar itself reached before the slip (the upright
        # stem j stands (j - 1) s ahead of the first)
        touched = max(int(cm[k]), min(t, 1 + int(np.floor(ey[k] / job.spacing))))
        if t > 1 and touched < t:  # the last stem was never touched: rows of `touched` or more are this one
            saturated = touched
            for arr in (fx, f, py, ey, u, cm, fold, trace):
                arr[saturated - 1 :] = arr[k]
            computed[saturated - 1 :] = True
            break
    _fill_in_t(fx, f, py, ey, u, cm, fold, trace, computed)
    return NodeRuns(fx, f, py, ey, u, cm, fold, trace, saturated, time.process_time() - t0, computed)


def _fill_in_t(fx: Array, f: Array, py: Array, ey: Array, u: NDArray[np.int64], cm: NDArray[np.int64],
               fold: NDArray[np.bool_], trace: Array, computed: NDArray[np.bool_]) -> None:  # fmt: skip
    """Interpolate in t the row lengths not run, between the runs (in place; NaN beyond the last run)."""
    ts = np.arange(1, fx.size + 1)
    have = computed & np.isfinite(fx)
    miss = ~computed & (ts < ts[have].max()) if have.any() else np.zeros(fx.size, dtype=bool)
    if not miss.any() or have.sum() < 2:
        return
    th, tm = ts[have], ts[miss]
    fx[miss] = tm * np.exp(PchipInterpolator(th, np.log(fx[have] / th))(tm))
    f[miss] = tm * np.exp(PchipInterpolator(th, np.log(f[have] / th))(tm))
    for arr in (py, ey):
        arr[miss] = np.interp(tm, th, arr[have])
    u[miss] = np.minimum(tm, np.ceil(np.interp(tm, th, u[have]))).astype(np.int64)
    cm[miss] = np.minimum(tm, np.ceil(np.interp(tm, th, cm[have]))).astype(np.int64)
    fold[miss] = np.interp(tm, th, fold[have].astype(float)) > 0.5
    for j in range(trace.shape[1]):
        trace[miss, j] = np.interp(tm, th, trace[have, j])


def run_nodes(
    height_ratios: Array,
    spacing_ratios: Array,
    *,
    max_stems: int = MAX_STEMS,
    segments: int = DEFAULT_SEGMENTS,
    samples: int = TRACE_SAMPLES,
    jobs: int = 1,
    runner: Callable[[NodeJob], NodeRuns] = node_runs,
    mapper: MapRuns | None = None,
) -> list[NodeRuns]:
    """runner (node_runs) at every (h/l, s/l) pair, row-major; longest first (low bar, close spacing)."""
    items = [
        NodeJob(float(h), float(s), max_stems, segments, samples)
        for h in height_ratios
        for s in spacing_ratios
    ]
    run = [k for k, it in enumerate(items) if is_run_node(it.height, it.spacing)]
    order = sorted(run, key=lambda k: (items[k].height + 2.0 * np.log10(items[k].spacing), k))
    ordered = [items[k] for k in order]
    done = mapper(runner, ordered) if mapper is not None else map_runs(runner, ordered, jobs)
    out: list[NodeRuns | None] = [None] * len(items)
    for k, r in zip(order, done, strict=True):
        out[k] = r
    n_s = len(spacing_ratios)
    for i in range(len(height_ratios)):
        row = out[i * n_s : (i + 1) * n_s]
        if any(r is None for r in row):
            out[i * n_s : (i + 1) * n_s] = _fill_in_s(row, np.asarray(spacing_ratios, float))
    return [r for r in out if r is not None]


def is_run_node(height: float, spacing: float) -> bool:
    """True where the table's node is run; False: filled along its h/l row (`_fill_in_s`)."""
    coarse = bool(np.isclose(COARSE_SPACING_RATIOS, spacing, rtol=1e-9, atol=0).any())
    return coarse or height >= FINE_FROM_HEIGHT - 1e-9


def _fill_in_s(row: list[NodeRuns | None], spacing_ratios: Array) -> list[NodeRuns | None]:
    """The row's nodes not run, from its run nodes: PCHIP in ln s/l of the logs of the peaks and
    travels, and of the normalized traces; the chain lengths and `saturated` the larger of the two
    run nodes around (as exact mode takes the chain over a cell), folded if either folded."""
    have = [j for j, r in enumerate(row) if r is not None]
    xs = np.log(spacing_ratios[have])
    runs = [row[j] for j in have]
    assert all(r is not None for r in runs)

    def along(name: str, log: bool) -> Array:
        v = np.stack([getattr(r, name) for r in runs]).astype(float)
        v = np.log(v) if log else v
        with np.errstate(invalid="ignore"):
            return PchipInterpolator(xs, v, axis=0)(np.log(spacing_ratios))

    logs = {name: along(name, True) for name in ("fx_peak", "f_peak", "peak_y", "end_y")}
    trace = along("trace", False)
    out = list(row)
    for j, r in enumerate(row):
        if r is not None:
            continue
        hi = int(np.searchsorted(have, j))
        a, b = runs[hi - 1], runs[hi]
        assert a is not None and b is not None
        out[j] = NodeRuns(
            np.exp(logs["fx_peak"][j]), np.exp(logs["f_peak"][j]), np.exp(logs["peak_y"][j]),
            np.exp(logs["end_y"][j]), np.maximum(a.in_contact, b.in_contact),
            np.maximum(a.chain_max, b.chain_max), a.folded | b.folded, trace[j],
            max(a.saturated, b.saturated), 0.0, np.zeros(a.fx_peak.size, dtype=bool),
        )  # fmt: skip
    return out


def lone_run(height: float) -> tuple[float, float, float]:
    """(Fx peak, F peak, slip travel) of a lone stem at bar height h/l, dimensionless."""
    tr = run_row(height, 1.0, 1, first_only=True, max_step=MAX_STEP)
    return float(tr.peak_fx[0]), float(tr.peak_f[0]), float(tr.slip_xb[0])


def run_lone(height_ratios: Array, jobs: int = 1, mapper: MapRuns | None = None) -> dict[str, Array]:
    """The lone-stem arrays of the table (`lone_*`) at the given h/l."""
    hs = [float(h) for h in height_ratios]
    out = np.array(mapper(lone_run, hs) if mapper is not None else map_runs(lone_run, hs, jobs))
    return {"lone_height_ratios": np.asarray(height_ratios, float), "lone_fx_peak_hat": out[:, 0],
            "lone_f_peak_hat": out[:, 1], "lone_end_y": out[:, 2]}  # fmt: skip


# the shipped table's nodes: h/l 0.45..0.95 in steps of 0.05, of 0.025 from 0.85 (where the chain's
# reach below changes fastest with h/l, so the rows read at it lie far apart in s/l); s/l 0.01..0.055
# log-spaced (x1.76), from 0.055 to 0.3 four times as dense (x1.073), then towards the lone-stem limit
# (s/l >= 1: stems of length l cannot reach the next one). Why so dense from 0.055: the peak has a kink
# in s/l (and h/l) wherever the chain at the peak loses a stem, near (u - 1) s/l = sqrt(1 - (h/l)^2);
# ln(peak) jumps in slope there by 0.2 (u 6 -> 5) to 0.6 (u 3 -> 2) per unit ln s/l, so a cell of
# width w holding a kink is off by up to slope jump * w / 4 (measured: 1.9 % on the validation grid at
# x1.33)
TABLE_HEIGHT_RATIOS: Array = np.round(np.concatenate([np.linspace(0.4, 0.85, 10), [0.875, 0.9, 0.925, 0.95]]),
                                      4)  # fmt: skip
_LOG_SPACINGS = np.geomspace(0.01, 0.3, 7)
_DENSE_MIDS = np.sqrt(_LOG_SPACINGS[1:3] * _LOG_SPACINGS[2:4])  # s/l 0.0234, 0.0413
TABLE_SPACING_RATIOS: Array = np.sort(np.concatenate([
    _LOG_SPACINGS[:3], _DENSE_MIDS, np.geomspace(_LOG_SPACINGS[3], 0.3, 25), np.geomspace(0.3, 0.45, 7)[1:],
    [0.7, 1.0]]))
# (the nodes from 0.3 to 0.45 only support the interpolation below 0.3: exact mode reads the rows of
# deeper bars at larger s/l, see exact_table). Every node is run from h/l 0.45 (filling the fine
# spacings of the rows below 0.65 from their coarse nodes was off by up to 3 %, docs/hifi.md); the
# row 0.40, there for a round bar's contact below its centre, has its nodes between the coarse ones
# (x1.33 from 0.055) filled from its run nodes along ln s/l (`_fill_in_s`)
COARSE_SPACING_RATIOS: Array = np.sort(np.concatenate([
    _LOG_SPACINGS, _DENSE_MIDS, np.sqrt(_LOG_SPACINGS[3:-1] * _LOG_SPACINGS[4:]), [0.45, 0.7, 1.0]]))
FINE_FROM_HEIGHT = 0.45
# lone stems on a fine h/l grid (every fourth node is a table node): the table interpolates the peaks
# and slip travels relative to the lone stem's at the same h/l, which carries most of their change
LONE_HEIGHT_RATIOS: Array = np.round(np.linspace(0.4, 0.95, 45), 5)


def table_arrays(
    runs: list[NodeRuns], height_ratios: Array, spacing_ratios: Array, segments: int
) -> dict[str, Array]:
    """The peak and trace table as named arrays (n_h, n_s, max_stems[, samples]) for `exact_table`."""
    shape = (len(height_ratios), len(spacing_ratios))

    def stack(name: str) -> Array:
        return np.stack([getattr(r, name) for r in runs]).reshape(*shape, *np.shape(getattr(runs[0], name)))

    return {
        "height_ratios": np.asarray(height_ratios, float),
        "spacing_ratios": np.asarray(spacing_ratios, float),
        "segments": np.asarray(segments),
        "fx_peak_hat": stack("fx_peak"),
        "f_peak_hat": stack("f_peak"),
        "peak_y": stack("peak_y"),
        "end_y": stack("end_y"),
        "in_contact": stack("in_contact"),
        "chain_max": stack("chain_max"),
        "folded": stack("folded"),
        "trace_shape": stack("trace").astype(np.float32),
        "saturated": stack("saturated").astype(np.int64),
        "computed": np.stack([np.ones(r.fx_peak.size, bool) if r.computed is None else r.computed
                              for r in runs]).reshape(*shape, -1),
        "cpu_s": stack("cpu_s"),
    }
