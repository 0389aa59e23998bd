"""The loads' correction across geometries (`solver/loads_surrogate.py`) against fresh reference runs.

Shown: at nodes of geometries it was not fitted to (drawn here; none is in the shipped ratios), the
shipped fit's Fx ratio is within 1 % of the two direct reference runs of each node (two lone stems,
rows of 3 and 5 stems) (the issue's
target for exact mode with loads against fresh direct runs; its held-out maximum at the checked
loads is 0.55 %, docs/hifi.md); it answers nothing outside its reach (a stem count it was not
fitted to, loads beyond its nodes, another mesh); and the shipped coefficients are the least-squares
fit of the shipped ratios (what `loads_surrogate_fit` writes), so the two files cannot drift apart.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from stemflex.solver import loads_exact
from stemflex.solver.loads_store import read_ratios
from stemflex.solver.loads_surrogate import DATA_FILE, shipped
from stemflex.solver.loads_surrogate_fit import coefficients

DATA = Path(str(resources.files("stemflex.solver").joinpath("data")))
TRAINING = DATA / "loads_ratios_fit.json"
TARGET = 0.01


def _fresh_nodes() -> list[loads_exact.RatioKey]:
    """Two lone stems, a short row and a longer one of wheat-like geometries, inside the checked loads."""
    rng = np.random.default_rng(20261225)
    nodes = []
    for t in (1, 1, 3, 5):
        h = round(float(rng.uniform(0.55, 0.8)), 6)
        s = 1.0 if t == 1 else round(float(rng.uniform(0.015, 0.035)), 6)
        w, q = round(0.2 * int(rng.integers(1, 7)), 6), round(0.2 * int(rng.integers(0, 3)), 6)
        nodes.append((h, s, t, w, q, round(float(rng.uniform(0.0, 0.3)), 3), loads_exact.RATIO_SEGMENTS))
    return nodes


@pytest.mark.parametrize("key", _fresh_nodes(), ids=lambda k: f"t{k[2]}-h{k[0]:.3f}-w{k[3]:.1f}-mu{k[5]}")
def test_the_fit_across_geometries_is_within_1_percent_of_fresh_runs(key: loads_exact.RatioKey) -> None:
    fitted = read_ratios(TRAINING)
    assert not any(k[:3] == key[:3] for k in fitted), "a fitted geometry is not a fresh one"
    surrogate = shipped()
    assert surrogate is not None
    got = surrogate.ratio(key)
    assert got is not None, key
    direct = loads_exact.compute_ratio(key)  # the node's own two reference runs
    error = got[0] / direct.fx_ratio - 1.0
    assert abs(error) < TARGET, (key, got, direct)
    print(f"{key}: fit {got[0]:.5f}, runs {direct.fx_ratio:.5f} ({error:+.3%})")


def test_the_fit_answers_nothing_outside_its_reach() -> None:
    surrogate = shipped()
    assert surrogate is not None and surrogate.reference == loads_exact.REFERENCE_VERSION
    row = surrogate.fits["row"]
    inside = (0.7, 0.02, min(row.stems), 0.4, 0.2, 0.15, loads_exact.RATIO_SEGMENTS)
    assert surrogate.ratio(inside) is not None
    fitted = set().union(*(f.stems for f in surrogate.fits.values()))
    stems = next(t for t in range(2, 40) if t not in fitted)
    assert surrogate.ratio((*inside[:2], stems, *inside[3:])) is None  # a stem count it never saw
    assert surrogate.ratio((0.95, *inside[1:])) is None  # h/l beyond its nodes
    assert surrogate.ratio((*inside[:3], 3.0, *inside[4:])) is None  # a head beyond them
    assert surrogate.ratio((*inside[:6], 8)) is None  # another mesh


def test_the_shipped_coefficients_are_the_fit_of_the_shipped_ratios() -> None:
    doc = json.loads((DATA / DATA_FILE).read_text(encoding="utf-8"))
    assert doc["reference"] == loads_exact.REFERENCE_VERSION and doc["segments"] == loads_exact.RATIO_SEGMENTS
    ratios = read_ratios(TRAINING)
    for kind, fit in doc["fits"].items():
        again = coefficients(ratios, kind, fit["degree"])
        for name in ("centre", "half", "low", "high", "ln_fx", "ln_f"):
            assert np.allclose(again[name], fit[name], rtol=1e-9, atol=1e-12), (kind, name)
        assert again["stems"] == fit["stems"] and again["powers"] == fit["powers"]
