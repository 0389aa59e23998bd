"""Exact mode with heads, own weight and bar friction: the shipped table times a correction ratio.

Why: the shipped table (`exact_table`) holds weightless, frictionless peaks; rebuilding it with three
more axes (W l^2/EI, q l^3/EI, mu) would take days of CPU. The loads change the first-stem peak by a
ratio C = peak(loads) / peak(none) of the same geometry; at 12 segments C is within 0.21 % of 24
segments on the rows measured (docs/hifi.md: about as fast as the peaks themselves converge, not
faster), and the table gives the weightless peak at its own 48 segments. So:
fx_hat(h/l, s/l, t; w, q, mu) = table fx_hat(h/l, s/l, t) * C(h/l, s/l, t; w, q, mu), C from two
direct reference runs (first stem only, RATIO_SEGMENTS segments), each kept (`functools.lru_cache`).

EI is unknown and w = W l^2 / EI, q = q_stem l^3 / EI depend on it: EI = Fx l^2 / (fx_hat C(EI)) is
solved to its fixed point by the secant method in ln EI (C falls with a heavier head relative to the
stem, so it starts from the weightless EI; 3-5 evaluations of C to 1e-5).

Where the runs happen: in this process by default; the live daemon hands them to a worker process
(`fetching`: `daemon/pipeline/loads_worker.py`) and asks for a plot's grid nodes at its start
(`collecting`: `daemon/pipeline/loads_ahead.py`); ratios are kept on disk across runs
(`solver/loads_store.py`, keyed by `RatioKey` and REFERENCE_VERSION).
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from stemflex.solver.errors import SolverError
from stemflex.solver.hifi_row import RowSolveError, run_row
from stemflex.solver.loads import StemLoads, buckling_fraction

RATIO_SEGMENTS = 12  # segments of the correction runs (C within 0.21 % of 24 segments, docs/hifi.md)
# the range measured against fresh direct runs (docs/hifi.md): outside it the result is flagged
CHECKED_HEAD, CHECKED_STEM, CHECKED_MU = 1.2, 0.4, 0.35
# grid of the correction in (w, q): bilinear interpolation between nodes this far apart is within
# 0.01 % of direct runs (docs/hifi.md)
HEAD_STEP, STEM_STEP = 0.2, 0.2
_KEY_DIGITS = 6  # the ratio's cache key: loads rounded to 1e-6 (C moves by < 1e-6 per 1e-6 of them)
_EI_TOL = 1e-5  # relative change of EI at which the fixed point stops
_MAX_ITER = 12
_MAX_RATIOS = 8192  # ratios kept (two reference runs each)
# monotonic deadline (s) after which no new reference run starts (None: no bound); per thread/context
_DEADLINE: contextvars.ContextVar[float | None] = contextvars.ContextVar("loads_deadline", default=None)
# what a kept ratio was computed with: bump when the reference's physics or mesh changes, so ratios
# kept on disk by an older reference are not used (`loads_store`)
REFERENCE_VERSION = "hifi-loads-1"
# one correction ratio's inputs: h/l, s/l, t, w = W l^2/EI, q = q l^3/EI, mu, segments (rounded)
RatioKey = tuple[float, float, int, float, float, float, int]
_RATIOS: dict[RatioKey, LoadedPeak] = {}
# nodes whose runs fail the same way every time (a buckled stem, a reference that cannot follow the
# bar): the error's class and message, raised again without a run
_FAILED: dict[RatioKey, tuple[type[Exception], str]] = {}
_RUNS = [0]  # loaded reference runs made in this process
# the keys a planning pass asks for and finds missing (None: not planning), `collecting`
_COLLECT: contextvars.ContextVar[list[RatioKey] | None] = contextvars.ContextVar(
    "loads_collect", default=None
)
# where a missing ratio comes from instead of this process's runs (`fetching`): called with the key
# and the monotonic deadline (None: none), returns the ratio or raises (CorrectionPending past it)
Fetch = Callable[["RatioKey", "float | None"], "LoadedPeak"]
_FETCH: contextvars.ContextVar[Fetch | None] = contextvars.ContextVar("loads_fetch", default=None)
# the keys a node past the deadline was stood in for by the correction across geometries
# (`approximating`; None: no stand-in, the node is pending)
_STOOD_IN: contextvars.ContextVar[list[RatioKey] | None] = contextvars.ContextVar(
    "loads_stood_in", default=None
)


def forget_kept() -> None:
    """Drop every kept ratio, failure and weightless peak (benchmarks of the cold cost)."""
    _RATIOS.clear()
    _FAILED.clear()
    _bare_peaks.cache_clear()


def kept(key: RatioKey) -> LoadedPeak | None:
    """The ratio of one node if this process keeps it."""
    return _RATIOS.get(key)


def keep(key: RatioKey, got: LoadedPeak) -> None:
    """Keep one node's ratio (computed here, by a worker process or read from disk)."""
    if key not in _RATIOS and len(_RATIOS) >= _MAX_RATIOS:
        _RATIOS.pop(next(iter(_RATIOS)))  # the oldest
    _RATIOS[key] = got


def keep_failure(key: RatioKey, error: Exception) -> None:
    """Keep that one node's runs fail with ``error`` (BucklingError, RowSolveError): raised again."""
    if isinstance(error, (ValueError, RowSolveError)) and not isinstance(error, CorrectionPending):
        _FAILED[key] = (type(error), str(error))


def kept_items() -> list[tuple[RatioKey, LoadedPeak]]:
    """Every ratio this process keeps (to write to disk: `loads_store`)."""
    return list(_RATIOS.items())


def compute_ratio(key: RatioKey) -> LoadedPeak:
    """The two reference runs of one node (the weightless one kept per geometry): no bound, no
    fetch; raises what the runs raise (BucklingError, RowSolveError). What a worker process runs."""
    h, s, t, w, q, mu, segments = key
    bx, bf = _bare_peaks(h, s, t, segments)
    tr = run_row(h, s, t, segments=segments, first_only=True, head=w, stem_weight=q, bar_friction=mu)
    _RUNS[0] += 1
    return LoadedPeak(float(tr.peak_fx[0]) / bx, float(tr.peak_f[0]) / bf)


@contextlib.contextmanager
def _keys_in(var: contextvars.ContextVar[list[RatioKey] | None]) -> Iterator[list[RatioKey]]:
    """A fresh list of keys set in ``var`` for the block (the block's own: threads and contexts apart)."""
    keys: list[RatioKey] = []
    token = var.set(keys)
    try:
        yield keys
    finally:
        var.reset(token)


@contextlib.contextmanager
def collecting() -> Iterator[list[RatioKey]]:
    """Within the block no run starts: a missing ratio is appended to the yielded list (once) and
    answered 1.0 (a stand-in: the block's results mean nothing). What a plan of a plot's nodes uses:
    the same solve as the plot end, so the same keys."""
    with _keys_in(_COLLECT) as keys:
        yield keys


@contextlib.contextmanager
def fetching(fetch: Fetch | None) -> Iterator[None]:
    """Within the block a missing ratio comes from ``fetch(key, deadline)`` (a worker process), not
    from runs in this process; None: this process's runs."""
    token = _FETCH.set(fetch)
    try:
        yield
    finally:
        _FETCH.reset(token)


def runs_made() -> int:
    """Reference runs made in this process so far (loaded ones and weightless ones)."""
    return _RUNS[0] + _bare_peaks.cache_info().misses


# ends the message of a correction left to a replay: how a result's error says it is only pending
PENDING_MARK = "beyond the live daemon's time bound: a replay of the log applies it"


class CorrectionPending(SolverError, ValueError):
    """The loads' correction of this geometry needs reference runs that would overrun the time bound
    (`time_bound`): the live daemon does not hold its loop for them; a replay computes them."""


def pending_error(key: RatioKey) -> CorrectionPending:
    """The error of a node not ready by the deadline."""
    h, s, t = key[:3]
    return CorrectionPending(
        f"the loads' correction at h/l {h:.4g}, s/l {s:.4g}, {t} stems needs reference runs " + PENDING_MARK
    )


@contextlib.contextmanager
def time_bound(seconds: float | None) -> Iterator[None]:
    """Within the block, a correction that is not kept yet may start reference runs for ``seconds``
    only; past that, CorrectionPending. None: no bound (replay, the CLI)."""
    token = _DEADLINE.set(None if seconds is None else time.monotonic() + seconds)
    try:
        yield
    finally:
        _DEADLINE.reset(token)


def check_time_bound(what: str) -> None:
    """Raise CorrectionPending when the block's `time_bound` has passed: another solver's reference
    runs (``what`` needs them) honour the same bound."""
    deadline = _DEADLINE.get()
    if deadline is not None and time.monotonic() >= deadline:
        raise CorrectionPending(f"{what} needs reference runs " + PENDING_MARK)


@dataclass(frozen=True)
class LoadedPeak:
    """Correction ratios of the first stem's Fx peak and total-force peak (loaded / weightless)."""

    fx_ratio: float
    f_ratio: float


@functools.lru_cache(maxsize=512)
def _bare_peaks(h: float, s: float, t: int, segments: int) -> tuple[float, float]:
    tr = run_row(h, s, t, segments=segments, first_only=True)
    return float(tr.peak_fx[0]), float(tr.peak_f[0])


def _ratio_cached(h: float, s: float, t: int, w: float, q: float, mu: float, segments: int) -> LoadedPeak:
    key: RatioKey = (h, s, t, w, q, mu, segments)
    got = _RATIOS.get(key)
    if got is not None:
        return got
    failed = _FAILED.get(key)
    if failed is not None:
        raise failed[0](failed[1])
    collect = _COLLECT.get()
    if collect is not None:
        if key not in collect:
            collect.append(key)
        return LoadedPeak(1.0, 1.0)
    deadline = _DEADLINE.get()
    fetch = _FETCH.get()
    try:
        if fetch is not None:
            got = fetch(key, deadline)
        else:
            if deadline is not None and time.monotonic() >= deadline:  # a bound of 0 s starts none
                raise pending_error(key)
            try:
                got = compute_ratio(key)
            except (ValueError, RowSolveError) as exc:
                keep_failure(key, exc)
                raise
    except CorrectionPending:
        stand_in = _stand_in(key)
        if stand_in is None:
            raise
        return stand_in  # not kept: the node's own runs replace it
    keep(key, got)
    return got


@contextlib.contextmanager
def approximating() -> Iterator[list[RatioKey]]:
    """Within the block a node past the deadline is stood in for by the correction across geometries
    (`loads_surrogate`) where it reaches (inside its fitted nodes and the checked loads), never kept;
    the yielded list holds the nodes stood in for (empty: the result is exact mode's own)."""
    with _keys_in(_STOOD_IN) as keys:
        yield keys


def _stand_in(key: RatioKey) -> LoadedPeak | None:
    stood_in = _STOOD_IN.get()
    _h, _s, _t, w, q, mu, _segments = key
    if stood_in is None or w > CHECKED_HEAD or q > CHECKED_STEM or mu > CHECKED_MU:
        return None
    from stemflex.solver.loads_surrogate import shipped

    surrogate = shipped()
    got = None if surrogate is None or surrogate.reference != REFERENCE_VERSION else surrogate.ratio(key)
    if got is None:
        return None
    stood_in.append(key)
    return LoadedPeak(*got)


def direct_correction(
    h: float, s: float, t: int, w: float, q: float, mu: float, segments: int | None = None
) -> LoadedPeak:
    """C from two reference runs at exactly these loads (kept); segments None: RATIO_SEGMENTS."""
    if w == 0.0 and q == 0.0 and mu == 0.0:
        return LoadedPeak(1.0, 1.0)
    n = RATIO_SEGMENTS if segments is None else int(segments)
    r = _KEY_DIGITS
    return _ratio_cached(round(h, 12), round(s, 12), int(t), round(w, r), round(q, r), round(mu, r), n)


def correction(
    h: float, s: float, t: int, w: float, q: float, mu: float, segments: int | None = None
) -> LoadedPeak:
    """C at h/l, s/l, t stems for head w = W l^2/EI, own weight q = q l^3/EI and bar friction mu.

    Bilinear in (w, q) between grid nodes HEAD_STEP x STEM_STEP apart at this mu (a session's plots,
    whose EI and masses differ, then share the direct runs of a few nodes); where a grid node buckles,
    the direct runs at (w, q) themselves. Raises BucklingError where the stem cannot stand upright under
    w and q, RowSolveError where the reference cannot follow the bar."""
    i, j = math.floor(w / HEAD_STEP), math.floor(q / STEM_STEP)
    a, b = w / HEAD_STEP - i, q / STEM_STEP - j
    corners = [
        (i + di, j + dj, (a if di else 1.0 - a) * (b if dj else 1.0 - b)) for di in (0, 1) for dj in (0, 1)
    ]
    try:
        got = [(direct_correction(h, s, t, ci * HEAD_STEP, cj * STEM_STEP, mu, segments), c)
               for ci, cj, c in corners if c > 0.0]  # fmt: skip
    except CorrectionPending:  # a ValueError too, but no node's buckling: the bound's own answer
        raise
    except ValueError:  # a node beyond the buckling load (BucklingError)
        return direct_correction(h, s, t, w, q, mu, segments)
    return LoadedPeak(sum(c * g.fx_ratio for g, c in got), sum(c * g.f_ratio for g, c in got))


@dataclass(frozen=True)
class LoadedSolve:
    """One configuration solved with loads: EI (N*mm^2), the ratios used, (w, q) at that EI, the count of
    ratio evaluations."""

    ei_n_mm2: float
    ratio: LoadedPeak
    w: float
    q: float
    evaluations: int


def forward(h: float, s: float, t: int, length_mm: float, ei_n_mm2: float, loads: StemLoads) -> LoadedSolve:
    """The loaded ratio at a known EI (the forces from EI)."""
    w, q, mu = loads.dimensionless(ei_n_mm2, length_mm)
    return LoadedSolve(ei_n_mm2, correction(h, s, t, w, q, mu), w, q, 1)


def inverse(
    h: float,
    s: float,
    t: int,
    length_mm: float,
    bare_ei_n_mm2: float,
    loads: StemLoads,
    *,
    use_total: bool = False,
) -> LoadedSolve:
    """EI with loads from the weightless EI that the table gives for the same peak (EI_0 = Fx l^2 /
    fx_hat): the fixed point EI = EI_0 / C(EI). use_total: the peak is the total bar force (F, not Fx).

    The start is the lone stem's fixed point at this h/l (rows), or the weightless EI, or where that
    would put the head at 80 % of the buckling load, a stiffer stem (the peak of a loaded stem needs
    EI above its buckling EI)."""
    if not (bare_ei_n_mm2 > 0.0 and math.isfinite(bare_ei_n_mm2)):
        raise ValueError(f"the weightless EI must be finite and > 0, got {bare_ei_n_mm2!r}")
    w1, q1, _ = loads.dimensionless(1.0, length_mm)  # w, q at EI = 1: w = w1 / EI
    ei_min = float(buckling_fraction(loads, 1.0, length_mm)) / 0.8
    evals = 0

    def g(log_ei: float) -> tuple[float, LoadedPeak]:
        nonlocal evals
        ei = math.exp(log_ei)
        c = correction(h, s, t, w1 / ei, q1 / ei, loads.bar_friction)
        evals += 1
        ratio = c.f_ratio if use_total else c.fx_ratio
        return log_ei - (math.log(bare_ei_n_mm2) - math.log(ratio)), c

    x0 = math.log(max(bare_ei_n_mm2, ei_min))
    if t > 1:  # start from the lone stem's fixed point (its runs take a tenth of a row's): fewer nodes
        lone = inverse(h, 1.0, 1, length_mm, bare_ei_n_mm2, loads, use_total=use_total)
        x0 = math.log(max(lone.ei_n_mm2, ei_min))
    g0, _ = g(x0)
    x1 = x0 - g0  # the plain fixed-point step
    for _ in range(_MAX_ITER):
        g1, c1 = g(x1)
        if abs(x1 - x0) < _EI_TOL:
            ei = math.exp(x1)
            return LoadedSolve(ei, c1, w1 / ei, q1 / ei, evals)
        slope = (g1 - g0) / (x1 - x0)
        x0, g0 = x1, g1
        x1 = x1 - g1 / slope if abs(slope) > 1e-3 else x1 - g1
    raise RowSolveError(f"the EI fixed point with loads did not converge in {_MAX_ITER} steps")

