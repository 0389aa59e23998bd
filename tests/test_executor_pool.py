"""The local pool: every item's result exactly once, in item order from map_ordered, with this
process taking items beside its spawned workers (one start-up fewer than ``jobs`` processes)."""

import os

from stemflex.daemon.compute.executor import completed, map_ordered


def square_and_pid(x: int) -> tuple[int, int]:
    return x * x, os.getpid()


def test_pool_of_three_delivers_each_item_once_and_this_process_takes_some() -> None:
    items = list(range(12))
    seen = list(completed(square_and_pid, items, jobs=3))
    assert sorted(i for i, _ in seen) == items  # each index exactly once
    assert all(r == i * i for i, (r, _) in seen)
    pids = {pid for _, (_, pid) in seen}
    # the first items are queued to the two workers before this process takes any, so both kinds
    # of process must appear however slowly the workers start
    assert os.getpid() in pids and len(pids - {os.getpid()}) >= 1
    assert [r for r, _ in map_ordered(square_and_pid, items, jobs=2)] == [i * i for i in items]
