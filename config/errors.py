"""The base of stemflex's own exceptions.

It lives in config because config is the lowest layer the drivers and the daemon both import
(config imports nothing of them). Each error also derives from the built-in it refines (ValueError,
OSError), so ``except ValueError`` keeps working. The solver imports nothing of stemflex: its
errors derive from ``stemflex.solver.errors.SolverError`` instead (see docs/architecture.md).
"""

from __future__ import annotations


class StemflexError(Exception):
    """An error stemflex raises on purpose (bad settings, a lost source, a refused command, ...)."""
