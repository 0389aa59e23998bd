"""CSV cells that a spreadsheet cannot run: the formula guard of every CSV stemflex writes.

A cell starting with ``=``, ``+``, ``-``, ``@``, a tab or a carriage return is a formula to Excel,
LibreOffice and Google Sheets (CSV injection: ``=HYPERLINK(...)`` in a plot id would run in the
breeders' spreadsheets). As OWASP recommends, such a cell gets a leading single quote and is
quoted; numbers (and ``;``-lists of numbers) that stemflex writes itself stay numbers. The guard is
idempotent (a guarded cell is not guarded again), so rows read back and rewritten stay the same.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

FORMULA_TRIGGERS = ("=", "+", "-", "@", "\t", "\r")
_NUMBERS = re.compile(r"-?\d+(\.\d+)?([eE][-+]?\d+)?(;-?\d+(\.\d+)?([eE][-+]?\d+)?)*")
_NEEDS_QUOTES = re.compile(r'[,"\r\n]')


def guarded(cell: str) -> bool:
    """True when ``cell`` has been neutralized (a single quote before a formula trigger)."""
    return len(cell) > 1 and cell[0] == "'" and cell[1] in FORMULA_TRIGGERS


def neutralize(cell: str) -> str:
    """``cell`` as a spreadsheet shows it as text: a quote before a formula trigger (not numbers)."""
    if cell and cell[0] in FORMULA_TRIGGERS and _NUMBERS.fullmatch(cell) is None:
        return "'" + cell
    return cell


def original(cell: str) -> str:
    """The value before ``neutralize`` (plot ids cannot start with a quote, so for them it is exact)."""
    return cell[1:] if guarded(cell) else cell


def csv_field(cell: str) -> str:
    """One field of a CSV line: neutralized, and quoted when guarded or holding , " CR or LF."""
    safe = neutralize(cell)
    if guarded(safe) or _NEEDS_QUOTES.search(safe):
        return '"' + safe.replace('"', '""') + '"'
    return safe


def csv_line(cells: Iterable[str]) -> str:
    """A whole CSV line with its newline (comma separated, the formula guard on every cell)."""
    fields = [csv_field(c) for c in cells]
    if fields == [""]:
        return '""\n'
    return ",".join(fields) + "\n"
