"""The breeders' plot plan: a CSV with ``plot_id`` and optional per-plot geometry, stepped through.

Columns: ``plot_id`` (required, unique), optional ``length``, ``height``, ``spacing`` (mm; ``_mm``
suffixes accepted) and ``beams`` (stem count), and any other columns (trial, rep, entry, ...), which
are carried unchanged to the plot's plots.csv row. An empty geometry cell means the settings'
default. Rows are measured in file order; ``plot next`` ends the open plot and starts the next one.
The service turns a step into explicit plot_end / plot_start events, so a log replays without its plan.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from stemflex.config.errors import StemflexError
from stemflex.daemon.log.control_events import ControlEvent

# accepted header spellings -> override key (units mm; beams a count)
GEOMETRY_COLUMNS = {
    "length": "length_mm",
    "length_mm": "length_mm",
    "height": "height_mm",
    "height_mm": "height_mm",
    "spacing": "spacing_mm",
    "spacing_mm": "spacing_mm",
    "beams": "beams",
    "stems": "beams",
}


class PlanError(StemflexError, ValueError):
    """A plot plan that cannot be used; the message names the file, line and column."""


@dataclass(frozen=True)
class PlanEntry:
    """One plot of the plan: its id, the geometry it overrides, the columns carried to the CSV."""

    plot_id: str
    overrides: dict[str, float | int] = field(default_factory=dict)
    extra: dict[str, str] = field(default_factory=dict)

    def start_event(self, t_mono_ns: int, t_wall_ns: int) -> ControlEvent:
        return ControlEvent.plot_start(self.plot_id, t_mono_ns, t_wall_ns, self.overrides, self.extra)


def _number(text: str, key: str, where: str) -> float | int:
    try:
        value = float(text)
    except ValueError:
        raise PlanError(f"{where}: {key} is not a number: {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise PlanError(f"{where}: {key} must be positive, got {text!r}")
    if key == "beams":
        if value != int(value):
            raise PlanError(f"{where}: beams must be a whole number of stems, got {text!r}")
        return int(value)
    return value


class PlotPlan:
    """The plan's entries and a cursor. ``advance()`` returns the next plot to measure (None at the end)."""

    def __init__(
        self, entries: Iterable[PlanEntry], source: str = "<plan>", extra_columns: Iterable[str] = ()
    ) -> None:
        self.entries = list(entries)
        self.source = source
        self.extra_columns = list(extra_columns)
        self.position = 0  # index of the next entry advance() returns
        seen: set[str] = set()
        for e in self.entries:
            if e.plot_id in seen:
                raise PlanError(f"{source}: plot_id {e.plot_id!r} appears twice")
            seen.add(e.plot_id)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> PlotPlan:
        try:
            text = Path(path).read_text(encoding="utf-8-sig")
        except (OSError, UnicodeDecodeError) as exc:
            raise PlanError(f"{path}: cannot read the plot plan: {exc}") from exc
        return cls.parse(text, str(path))

    @classmethod
    def parse(cls, text: str, source: str = "<plan>") -> PlotPlan:
        """Parse a plan CSV (comma, or semicolon / tab when the header uses that)."""
        first = text.splitlines()[0] if text.strip() else ""
        delimiter = max((",", ";", "\t"), key=first.count)
        reader = csv.reader(io.StringIO(text), delimiter=delimiter)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise PlanError(f"{source}: the plot plan is empty") from None
        keys = [h.lower() for h in header]
        if "plot_id" not in keys:
            raise PlanError(f"{source}: the plot plan needs a plot_id column (header: {', '.join(header)})")
        if len(set(keys)) != len(keys):
            raise PlanError(f"{source}: a column name appears twice in the header")
        id_col = keys.index("plot_id")
        extra_columns = [
            h for h, k in zip(header, keys, strict=True) if k != "plot_id" and k not in GEOMETRY_COLUMNS
        ]
        entries = []
        for line_no, row in enumerate(reader, start=2):
            if not any(cell.strip() for cell in row):
                continue  # blank lines are allowed
            where = f"{source}:{line_no}"
            if len(row) > len(header):
                raise PlanError(f"{where}: {len(row)} cells but the header has {len(header)} columns")
            row = row + [""] * (len(header) - len(row))
            plot_id = row[id_col].strip()
            if not plot_id:
                raise PlanError(f"{where}: empty plot_id")
            overrides: dict[str, float | int] = {}
            extra: dict[str, str] = {}
            for name, key, cell in zip(header, keys, row, strict=True):
                if key == "plot_id":
                    continue
                if key in GEOMETRY_COLUMNS:
                    if cell.strip():
                        target = GEOMETRY_COLUMNS[key]
                        if target in overrides:
                            raise PlanError(f"{where}: {target} given twice ({name})")
                        overrides[target] = _number(cell.strip(), target, f"{where} column {name}")
                else:
                    extra[name] = cell
            entries.append(PlanEntry(plot_id, overrides, extra))
        if not entries:
            raise PlanError(f"{source}: the plot plan has no plots")
        return cls(entries, source, extra_columns)

    def __len__(self) -> int:
        return len(self.entries)

    @property
    def remaining(self) -> int:
        return len(self.entries) - self.position

    def peek(self) -> PlanEntry | None:
        """The plot ``advance()`` would return, without moving."""
        return self.entries[self.position] if self.position < len(self.entries) else None

    def advance(self) -> PlanEntry | None:
        """The next plot to measure, and move past it (None when the plan is done)."""
        entry = self.peek()
        if entry is not None:
            self.position += 1
        return entry

    def find(self, plot_id: str) -> PlanEntry | None:
        """The entry of a plot id (a `plot start ID` that names a plan plot gets its geometry and columns)."""
        return next((e for e in self.entries if e.plot_id == plot_id), None)

    def seek(self, plot_id: str) -> None:
        """Continue after ``plot_id`` (the operator started that plot by id)."""
        for i, e in enumerate(self.entries):
            if e.plot_id == plot_id:
                self.position = i + 1
                return
        raise PlanError(f"{self.source}: no plot {plot_id!r} in the plan")

    def skip_done(self, done_ids: Iterable[str]) -> int:
        """After a restart: move past the leading plots already in plots.csv; returns how many."""
        done = set(done_ids)
        skipped = 0
        while self.position < len(self.entries) and self.entries[self.position].plot_id in done:
            self.position += 1
            skipped += 1
        return skipped
