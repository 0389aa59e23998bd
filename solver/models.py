"""Registry of solver models with the signature of `prbm.solve`, so callers pick one by name.

A model's module is imported when the model is first looked up: the exact table needs scipy's
interpolators (about a second of imports), which the PRBM and `stemflex solve` with the default
model do not.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator, Mapping
from typing import Any

from stemflex.solver.result import SolveResult

# model name -> module of stemflex.solver whose `solve` implements it
_MODULES = {"prbm": "prbm", "hifi": "exact_table"}


class _Models(Mapping[str, Callable[..., SolveResult]]):
    """Name -> solve function; the module is imported on first lookup."""

    def __getitem__(self, name: str) -> Callable[..., SolveResult]:
        module = importlib.import_module(f"stemflex.solver.{_MODULES[name]}")
        solve: Callable[..., SolveResult] = module.solve
        return solve

    def __iter__(self) -> Iterator[str]:
        return iter(_MODULES)

    def __len__(self) -> int:
        return len(_MODULES)


MODELS: Mapping[str, Callable[..., SolveResult]] = _Models()


def solve(model: str = "prbm", **kwargs: Any) -> SolveResult:
    """Solve with the named model (keys of MODELS); kwargs are those of `prbm.solve`."""
    try:
        fn = MODELS[model]
    except KeyError:
        raise ValueError(f"unknown model {model!r}; available: {', '.join(sorted(MODELS))}") from None
    return fn(**kwargs)
