"""The loads' correction across geometries: C(h/l, s/l, t; w, q, mu) as one smooth fit of kept ratios.

Why: exact mode with loads needs the ratio C of a plot's own nodes (`loads_exact`), two reference runs
each; a plot started on a new geometry has none kept, and the live daemon's plot end may wait 2 s
for them only (`loads_bound`), so a field whose every plot is a new geometry ended pending. C is a
smooth function of the six numbers of a node, so the ratios of many geometries (those the virtual
wheat field's replays computed, docs/hifi.md, "The correction across geometries") fix it to a
fraction of a percent where they lie: ln C is a polynomial of the node's numbers (the lone stem's
in h/l, w, q, mu; the rows' also in ln s/l and 1/t, rows of 2-4 stems apart), fitted by least squares
(`loads_surrogate_fit`). It stands in for a node only where the plot end cannot wait for its runs,
inside the box of the nodes it was fitted to; the plot is flagged ``loads_approximate`` and a replay
of the log computes the node itself. Pure: reads its coefficients from the package data once.
"""

from __future__ import annotations

import functools
import itertools
import json
import math
from dataclasses import dataclass
from importlib import resources

import numpy as np

DATA_FILE = "loads_surrogate.json"
_FORMAT = 1


def monomials(n_vars: int, degree: int) -> list[tuple[int, ...]]:
    """The exponent tuples of every monomial of ``n_vars`` variables up to ``degree``, in a fixed order."""
    out: list[tuple[int, ...]] = [(0,) * n_vars]
    for d in range(1, degree + 1):
        for comb in itertools.combinations_with_replacement(range(n_vars), d):
            out.append(tuple(comb.count(i) for i in range(n_vars)))
    return out


def design(x: np.ndarray, powers: list[tuple[int, ...]]) -> np.ndarray:
    """The columns of the monomials ``powers`` at the scaled points ``x`` (n, n_vars)."""
    return np.column_stack([np.prod(x ** np.array(p, float), axis=1) for p in powers])


SHORT_ROW = 4  # rows of 2 .. SHORT_ROW stems have a fit of their own (the chain is still growing)


def node_variables(h: float, s: float, t: int, w: float, q: float, mu: float) -> tuple[str, list[float]]:
    """The fit a node belongs to ("lone", "short" rows of 2-4 stems, longer "row"s) and its variables
    in that fit's order."""
    if t == 1:
        return "lone", [h, w, q, mu]
    return "short" if t <= SHORT_ROW else "row", [h, math.log(s), 1.0 / t, w, q, mu]


@dataclass(frozen=True)
class Fit:
    """One kind's polynomial: variables scaled to [-1, 1] over the fitted box, ln fx and ln f ratios."""

    centre: np.ndarray
    half: np.ndarray
    low: np.ndarray  # the box of the fitted nodes (unscaled)
    high: np.ndarray
    stems: frozenset[int]
    powers: list[tuple[int, ...]]
    ln_fx: np.ndarray
    ln_f: np.ndarray

    def predict(self, v: list[float], t: int) -> tuple[float, float] | None:
        """(fx ratio, f ratio) at the variables ``v``, or None outside the fitted box or stem counts."""
        x = np.asarray(v, float)
        if t not in self.stems or np.any(x < self.low - 1e-9) or np.any(x > self.high + 1e-9):
            return None
        row = design(((x - self.centre) / self.half)[None, :], self.powers)[0]
        return math.exp(float(row @ self.ln_fx)), math.exp(float(row @ self.ln_f))


@dataclass(frozen=True)
class Surrogate:
    """The fitted correction of one reference version and mesh; ``ratio`` is None where it does not
    reach (another version or mesh, a node outside the fitted nodes' box)."""

    reference: str
    segments: int
    fits: dict[str, Fit]

    def ratio(self, key: tuple[float, float, int, float, float, float, int]) -> tuple[float, float] | None:
        h, s, t, w, q, mu, segments = key
        if segments != self.segments:
            return None
        kind, v = node_variables(h, s, int(t), w, q, mu)
        fit = self.fits.get(kind)
        return None if fit is None else fit.predict(v, int(t))


def parse(doc: dict) -> Surrogate:
    """The surrogate of a coefficients document (`loads_surrogate_fit.document`); ValueError if it is
    not one."""
    if doc.get("format") != _FORMAT:
        raise ValueError(f"loads surrogate: format {doc.get('format')!r}, expected {_FORMAT}")
    fits = {}
    for kind, f in doc["fits"].items():
        powers = [tuple(int(e) for e in p) for p in f["powers"]]
        arrays = {k: np.asarray(f[k], float) for k in ("centre", "half", "low", "high", "ln_fx", "ln_f")}
        if arrays["ln_fx"].size != len(powers) or arrays["ln_f"].size != len(powers):
            raise ValueError(f"loads surrogate: {kind}: {len(powers)} monomials, coefficients differ")
        fits[kind] = Fit(stems=frozenset(int(t) for t in f["stems"]), powers=powers, **arrays)
    return Surrogate(str(doc["reference"]), int(doc["segments"]), fits)


@functools.cache
def shipped() -> Surrogate | None:
    """The package's surrogate (solver/data), or None where the package has none."""
    try:
        text = resources.files("stemflex.solver").joinpath("data", DATA_FILE).read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    return parse(json.loads(text))
