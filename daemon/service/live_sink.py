"""The pipeline's sink in the live service: outputs to the MCAP writer, rows to plots.csv, none lost."""

from __future__ import annotations

import logging
from typing import Any

from stemflex.daemon.log.topics import JsonTopic
from stemflex.daemon.results.plots_csv import PlotsCsv

log = logging.getLogger(__name__)


class LiveSink:
    """The pipeline's sink in the live service: outputs to the MCAP writer, rows to plots.csv.

    A row that cannot be written (disk full, I/O error) is kept and retried, never dropped; the
    last finished row is remembered for `stemflex status`.
    """

    def __init__(self, writer: Any, plots: PlotsCsv) -> None:
        self.writer = writer
        self.plots = plots
        self.last_row: dict[str, str] | None = None
        self.rows_written = 0
        self.rows_pending: list[dict[str, str]] = []
        self.csv_error: str | None = None

    def emit(self, topic: JsonTopic, message: dict[str, Any], log_time_ns: int) -> None:
        self.writer.write_json(topic, message, log_time_ns)

    def plot_finished(self, row: dict[str, str]) -> None:
        if not row.get("mcap_file"):
            path = self.writer.current_path
            row = {**row, "mcap_file": path.name if path else ""}
        self.last_row = dict(row)
        self.rows_pending.append(dict(row))
        self.retry()

    def retry(self) -> None:
        """Write the rows still pending (called per row and on every status tick)."""
        while self.rows_pending:
            row = self.rows_pending[0]
            try:
                self.plots.append(row)
            except (OSError, ValueError) as exc:
                if self.csv_error is None:
                    log.error(
                        "cannot write %s (plot %s kept, retrying): %s",
                        self.plots.path,
                        row.get("plot_id"),
                        exc,
                    )
                self.csv_error = str(exc)
                return
            self.rows_pending.pop(0)
            self.rows_written += 1
            self.csv_error = None
            log.info(
                "plot %s: EI %s N*mm^2, m %s, flags %s",
                row.get("plot_id"),
                row.get("ei_n_mm2") or "-",
                row.get("m") or "-",
                row.get("flags") or "none",
            )
