"""`stemflex table`: regenerate the exact-mode tables from reference runs (the solver does no file I/O)."""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

HELP = "rerun the reference behind the exact-mode table (peaks and traces) and write it"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, help="peak + trace table .npz (solver/data/hifi_table.npz)")
    parser.add_argument("--jobs", type=int, default=2, metavar="N", help="processes (default 2)")
    parser.add_argument(
        "--max-stems", type=int, default=12, metavar="T", help="rows of 1..T stems (default 12)"
    )
    parser.add_argument(
        "--heights", type=float, nargs="+", metavar="H", help="h/l nodes (default: the shipped)"
    )
    parser.add_argument(
        "--cluster", metavar="tcp://HOST:PORT", help="run on a Dask cluster (default: local processes)"
    )
    parser.add_argument("--cache", type=Path, metavar="DIR", help="keep each node's runs here and reuse them")


def _node_file(cache: Path, job: Any) -> Path:
    return (
        cache
        / f"node_h{job.height:.6f}_s{job.spacing:.6f}_t{job.max_stems}_n{job.segments}_k{job.samples}.npz"
    )


class _CachedNodeRuns:
    """node_runs, read from / written to a cache directory (picklable for the worker processes)."""

    def __init__(self, cache: Path) -> None:
        self.cache = cache

    def __call__(self, job: Any) -> Any:
        from stemflex.solver.table_build import NodeRuns, node_runs

        path = _node_file(self.cache, job)
        if path.exists():
            with np.load(path) as d:
                return NodeRuns(**{k: (d[k].item() if d[k].ndim == 0 else d[k]) for k in d.files})
        runs = node_runs(job)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, **asdict(runs))
        tmp.replace(path)
        return runs


def run(args: argparse.Namespace) -> int:
    from stemflex.daemon.cli import CommandError
    from stemflex.solver import table_build as tb
    from stemflex.solver.hifi_row import DEFAULT_SEGMENTS

    if args.out is None:
        raise CommandError("give --out")
    if args.jobs < 1 or not 1 <= args.max_stems <= 40:
        raise CommandError(
            f"--jobs must be >= 1 and --max-stems 1..40 (jobs={args.jobs}, max-stems={args.max_stems})"
        )
    from stemflex.daemon.compute.executor import map_ordered
    from stemflex.solver.parallel import ONE_BLAS_THREAD

    def mapper(fn: Any, items: list[Any]) -> list[Any]:
        """The executor that replays and the validation grid run on (local processes or a cluster)."""
        return map_ordered(fn, items, jobs=args.jobs, cluster=args.cluster, worker_env=ONE_BLAS_THREAD)

    if args.out is not None:
        t0 = time.perf_counter()
        hs = tb.TABLE_HEIGHT_RATIOS if args.heights is None else np.asarray(args.heights, float)
        ss = tb.TABLE_SPACING_RATIOS
        runner = tb.node_runs
        if args.cache is not None:
            args.cache.mkdir(parents=True, exist_ok=True)
            runner = _CachedNodeRuns(args.cache)
        runs = tb.run_nodes(hs, ss, max_stems=args.max_stems, runner=runner, mapper=mapper)
        arrays = tb.table_arrays(runs, hs, ss, DEFAULT_SEGMENTS)
        arrays |= tb.run_lone(tb.LONE_HEIGHT_RATIOS, mapper=mapper)
        wall = time.perf_counter() - t0
        payload: dict[str, Any] = {**arrays, "wall_s": wall, "jobs": args.jobs}
        np.savez_compressed(args.out, **payload)
        n_runs = int(sum(min(r.saturated, args.max_stems) for r in runs))
        cpu = float(arrays["cpu_s"].sum())
        print(f"{len(runs)} nodes, {n_runs} reference runs in {wall:.1f} s on {args.jobs} processes "
              f"(their CPU time {cpu:.0f} s) -> {args.out}")  # fmt: skip
    return 0
