"""Records taken from a running source by count (support for the source tests, not a test file)."""

from __future__ import annotations

import time


def take(src, n: int, timeout_s: float = 60.0) -> list:
    """The next ``n`` records (a count, not a time window; the timeout bounds a hung test)."""
    out, end = [], time.monotonic() + timeout_s
    while len(out) < n:
        assert time.monotonic() < end, f"{len(out)} of {n} records within {timeout_s} s"
        r = src.recv(0.05)
        if r is not None:
            out.append(r)
    return out
