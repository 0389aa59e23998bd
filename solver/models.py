"""Registry of solver models with the signature of `prbm.solve`, so callers pick one by name."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from stemflex.solver import exact_table, prbm
from stemflex.solver.result import SolveResult

MODELS: dict[str, Callable[..., SolveResult]] = {"prbm": prbm.solve, "hifi": exact_table.solve}


def solve(model: str = "prbm", **kwargs: Any) -> SolveResult:
    """Solve with the named model (keys of MODELS); kwargs are those of `prbm.solve`."""
    try:
        fn = MODELS[model]
    except KeyError:
        raise ValueError(f"unknown model {model!r}; available: {', '.join(sorted(MODELS))}") from None
    return fn(**kwargs)
