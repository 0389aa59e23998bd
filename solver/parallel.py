"""`map_runs`: reference runs on a process pool, results in input order.

Why one small function: every table of the reference (`table_build`) is a list of independent runs;
the executor behind it (here concurrent.futures' process pool, spawned workers with one BLAS thread
each) can be swapped for another (a Dask cluster) without touching the callers.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")

_BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
ONE_BLAS_THREAD = dict.fromkeys(_BLAS_THREAD_VARS, "1")  # the environment of worker processes


@contextmanager
def temporary_environment(values: dict[str, str] | Mapping[str, str]) -> Iterator[None]:
    """os.environ with `values` set for the block, restored after (what spawned workers inherit)."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def one_blas_thread_per_process() -> contextlib.AbstractContextManager[None]:
    """Environment for spawned workers: one BLAS thread each (two 2-thread BLAS pools on 2 cores make
    the reference's small solves 15-20x slower). Workers read these variables when importing numpy."""
    return temporary_environment(ONE_BLAS_THREAD)


def map_runs(fn: Callable[[T], R], items: Sequence[T], jobs: int = 1) -> list[R]:
    """[fn(item) for item in items], on `jobs` spawned processes when jobs > 1 (fn and items must pickle).

    Items are submitted in the given order (put the longest first so no worker is left with a long
    run at the end); results come back in the input order.
    """
    if jobs <= 1 or len(items) <= 1:
        return [fn(item) for item in items]
    ctx = multiprocessing.get_context("spawn")
    with one_blas_thread_per_process(), ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
        futures = [pool.submit(fn, item) for item in items]
        return [f.result() for f in futures]
