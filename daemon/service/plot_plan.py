"""The breeders' plot plan: a CSV with ``plot_id`` and optional per-plot geometry, stepped through.

Columns: ``plot_id`` (required, unique), optional ``length``, ``height``, ``spacing`` (mm; ``_mm``
suffixes accepted), ``beams`` (stem count), ``head_mass_g``, ``stem_mass_g`` (grams per stem, the
mean of a weighed sample) and ``bar_friction``, and any other columns (trial, rep, entry, ...), which
are carried unchanged to the plot's plots.csv row. An empty cell means the settings' default. A
row's geometry is held to a crop's (``config.bounds.geometry_problem``: a length in cm is refused
when the plan is read, naming the line). Rows are measured in file order; ``plot next`` ends the
open plot and starts the next one.
The service turns a step into explicit plot_end / plot_start events, so a log replays without its plan.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stemflex.config.bounds import (
    EXTRA_MAX_COLUMNS,
    EXTRA_VALUE_MAX_CHARS,
    FIT_KEY,
    LOAD_KEYS,
    check_column_name,
    check_override,
    check_plot_id,
    check_text,
    geometry_problem,
)
from stemflex.config.errors import StemflexError
from stemflex.daemon.log.control_events import ControlEvent
from stemflex.daemon.results.csv_rows import numbered_rows
from stemflex.daemon.results.plots_csv import COLUMNS

# accepted header spellings -> override key (units mm, g; beams a count, bar_friction_fit 0 or 1)
OVERRIDE_COLUMNS = {
    "length": "length_mm",
    "length_mm": "length_mm",
    "height": "height_mm",
    "height_mm": "height_mm",
    "spacing": "spacing_mm",
    "spacing_mm": "spacing_mm",
    "beams": "beams",
    "stems": "beams",
    "head_mass_g": "head_mass_g",
    "stem_mass_g": "stem_mass_g",
    "bar_friction": "bar_friction",
    "bar_friction_fit": "bar_friction_fit",  # 1 fits the plot's bar friction to its trace, 0 does not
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


MAX_PLAN_BYTES = 16 * 1024 * 1024  # a season's plan is far smaller
MAX_PLAN_ROWS = 100_000


def _number(text: str, key: str, where: str) -> float | int:
    try:
        value = float(text)
    except ValueError:
        if key == FIT_KEY:  # a switch typed as a word (yes, true): say what it takes
            raise PlanError(f"{where}: {key} must be 1 (fit the bar's friction) or 0 (do not), "
                            f"got {text[:40]!r}") from None  # fmt: skip
        raise PlanError(f"{where}: {key} is not a number: {text[:40]!r}") from None
    if value <= 0 and not (key in (*LOAD_KEYS, FIT_KEY) and value == 0):
        raise PlanError(f"{where}: {key} must be positive, got {text[:40]!r}")
    whole = math.isfinite(value) and value == int(value)
    if key == "beams" and not whole:
        raise PlanError(f"{where}: beams must be a whole number of stems, got {text[:40]!r}")
    try:
        return check_override(key, int(value) if key == "beams" else value, "plan")
    except ValueError as exc:
        raise PlanError(f"{where}: {exc}") from None


def _checked(where: str, check: Callable[..., str], *args: Any) -> str:
    """``check(*args)``; its ValueError as a PlanError that names the file and line."""
    try:
        return check(*args)
    except ValueError as exc:
        raise PlanError(f"{where}: {exc}") from None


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
            if Path(path).is_dir():
                raise PlanError(f"{path}: is a folder, not a plot plan")
            with open(path, "rb") as fh:
                data = fh.read(MAX_PLAN_BYTES + 1)  # bounded: /dev/zero is not a plan
            if len(data) > MAX_PLAN_BYTES:
                raise PlanError(f"{path}: larger than {MAX_PLAN_BYTES // 2**20} MiB: not a plot plan")
            text = data.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            where = f"{path}: not UTF-8 text at byte {exc.start}"
            raise PlanError(f"{where}: save the plan as UTF-8 CSV") from None
        except OSError as exc:
            raise PlanError(f"{path}: cannot read the plot plan: {exc}") from exc
        return cls.parse(text, str(path))

    @classmethod
    def parse(cls, text: str, source: str = "<plan>") -> PlotPlan:
        """Parse a plan CSV (comma, or semicolon / tab when the header uses that)."""
        if "\x00" in text:
            raise PlanError(f"{source}: holds NUL characters: not a CSV text file")
        first = text.splitlines()[0] if text.strip() else ""
        delimiter = max((",", ";", "\t"), key=first.count)
        reader = csv.reader(io.StringIO(text), delimiter=delimiter)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise PlanError(f"{source}: the plot plan is empty") from None
        except csv.Error as exc:
            raise PlanError(f"{source}:1: not a readable CSV header: {exc}") from None
        keys = [h.lower() for h in header]
        if "plot_id" not in keys:
            raise PlanError(f"{source}: the plot plan needs a plot_id column (header: {', '.join(header)})")
        if len(set(keys)) != len(keys):
            raise PlanError(f"{source}: a column name appears twice in the header")
        id_col = keys.index("plot_id")
        extra_columns = [
            h for h, k in zip(header, keys, strict=True) if k != "plot_id" and k not in OVERRIDE_COLUMNS
        ]
        reserved = {c.lower() for c in COLUMNS}
        for name in extra_columns:
            _checked(f"{source}:1", check_column_name, name, "plan column")
            if name.lower() in reserved:
                raise PlanError(f"{source}:1: plan column {name!r} clashes with a column of plots.csv")
        if len(extra_columns) > EXTRA_MAX_COLUMNS:
            raise PlanError(f"{source}:1: {len(extra_columns)} extra columns; at most {EXTRA_MAX_COLUMNS}")
        entries = []
        rows = numbered_rows(reader, source, PlanError)
        for line_no, row in rows:
            if not any(cell.strip() for cell in row):
                continue  # blank lines are allowed
            where = f"{source}:{line_no}"
            if len(row) > len(header):
                raise PlanError(f"{where}: {len(row)} cells but the header has {len(header)} columns")
            row = row + [""] * (len(header) - len(row))
            if not row[id_col].strip():
                raise PlanError(f"{where}: empty plot_id")
            plot_id = _checked(where, check_plot_id, row[id_col].strip())
            overrides: dict[str, float | int] = {}
            extra: dict[str, str] = {}
            for name, key, cell in zip(header, keys, row, strict=True):
                if key == "plot_id":
                    continue
                if key in OVERRIDE_COLUMNS:
                    if cell.strip():
                        target = OVERRIDE_COLUMNS[key]
                        if target in overrides:
                            raise PlanError(f"{where}: {target} given twice ({name})")
                        overrides[target] = _number(cell.strip(), target, f"{where} column {name}")
                else:
                    extra[name] = _checked(where, check_text, cell, f"column {name}", EXTRA_VALUE_MAX_CHARS)
            why = geometry_problem(*(overrides.get(k) for k in ("length_mm", "height_mm", "spacing_mm")))
            if why:
                raise PlanError(f"{where}: plot {plot_id}: {why}")
            entries.append(PlanEntry(plot_id, overrides, extra))
            if len(entries) > MAX_PLAN_ROWS:
                raise PlanError(f"{source}: more than {MAX_PLAN_ROWS} plots")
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
