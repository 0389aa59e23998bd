"""One way to run independent jobs: in this process, in a local process pool, or on a Dask cluster.

``completed(fn, items, jobs=..., cluster=...)`` yields ``(index, result)`` as jobs finish;
``map_ordered`` returns the results in the order of ``items``. The job function and the items must
be picklable (a module-level function), and on a cluster every worker must have stemflex installed
and see the files the items name (a shared file system). The local pool uses spawned processes (no
fork of a process with threads), started once and reused for every item, so each process pays its
imports once; this process takes items too, so ``jobs`` processes cost ``jobs - 1`` start-ups. On a
cluster, a worker that dies mid-job has its jobs rerun elsewhere by the scheduler; each item's
result is still delivered exactly once.

Replay (``stemflex replay``) and the reference grids (``stemflex validate --recompute``) run on it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, TypeVar

from stemflex.config.errors import StemflexError
from stemflex.solver.parallel import temporary_environment as _environment

T = TypeVar("T")
R = TypeVar("R")

CLUSTER_ENV = "STEMFLEX_CLUSTER"  # default scheduler address for --cluster


class ExecutorError(StemflexError, RuntimeError):
    """The executor cannot run: no ``distributed`` for a cluster, or the scheduler is unreachable."""


def default_jobs() -> int:
    """The cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def completed(
    fn: Callable[[T], R],
    items: Sequence[T],
    *,
    jobs: int | None = None,
    cluster: str | None = None,
    worker_env: Mapping[str, str] | None = None,
) -> Iterator[tuple[int, R]]:
    """``(index, fn(items[index]))`` for every item, as they finish. ``cluster``: a Dask scheduler
    address (``tcp://HOST:PORT``) or a ``distributed.Client``; else ``jobs`` local processes
    (default: the cores; 1 or a single item: this process). ``worker_env``: environment of the
    local worker processes (e.g. one BLAS thread each)."""
    items = list(items)
    if cluster is not None:
        yield from _on_cluster(fn, items, cluster)
        return
    jobs = default_jobs() if jobs is None else jobs
    if jobs <= 1 or len(items) <= 1:
        for i, item in enumerate(items):
            yield i, fn(item)
        return
    yield from _in_pool(fn, items, min(jobs, len(items)), worker_env or {})


def map_ordered(
    fn: Callable[[T], R],
    items: Sequence[T],
    *,
    jobs: int | None = None,
    cluster: str | None = None,
    worker_env: Mapping[str, str] | None = None,
) -> list[R]:
    """``[fn(item) for item in items]``, run as ``completed`` runs them."""
    out: dict[int, R] = dict(completed(fn, items, jobs=jobs, cluster=cluster, worker_env=worker_env))
    return [out[i] for i in range(len(items))]


def _in_pool(
    fn: Callable[[T], R], items: list[T], workers: int, env: Mapping[str, str]
) -> Iterator[tuple[int, R]]:
    """``workers - 1`` spawned processes and this one: this process takes the next item itself
    whenever none of theirs has finished (it has paid its imports already, a spawned worker pays
    them again), and keeps two items queued per worker so that none waits for it."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context("spawn")
    with _environment(env), ProcessPoolExecutor(workers - 1, mp_context=ctx) as pool:
        futures: dict[Future[R], int] = {}
        pending: set[Future[R]] = set()
        todo = iter(range(len(items)))

        def refill() -> None:
            while len(pending) < 2 * (workers - 1):
                i = next(todo, None)
                if i is None:
                    return
                f = pool.submit(fn, items[i])
                futures[f] = i
                pending.add(f)

        try:
            refill()
            while pending:
                done = {f for f in pending if f.done()}
                if not done:
                    i = next(todo, None)
                    if i is not None:  # nothing of theirs to hand on: do one here
                        yield i, fn(items[i])
                        continue
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                pending -= done
                for f in sorted(done, key=futures.__getitem__):
                    yield futures[f], f.result()
                refill()
            for i in todo:  # the workers' items are all done (or there are none): the rest here
                yield i, fn(items[i])
        finally:
            for f in pending:
                f.cancel()


def _on_cluster(fn: Callable[[T], R], items: list[T], cluster: Any) -> Iterator[tuple[int, R]]:
    try:
        import distributed
    except ImportError:
        raise ExecutorError("a cluster needs dask's distributed: pip install 'stemflex[cluster]'") from None
    own = isinstance(cluster, str)
    try:
        client = distributed.Client(cluster, timeout="20s") if own else cluster
    except OSError as exc:
        raise ExecutorError(f"cannot reach the Dask scheduler at {cluster}: {exc}") from None
    try:
        # pure=False: one task per item even when two items are equal; each future's result once
        futures = client.map(fn, items, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for f in distributed.as_completed(futures):
                yield index[f.key], f.result()
        finally:
            client.cancel([f for f in futures if not f.done()])
    finally:
        if own:
            client.close()
