"""A PipelineSink that keeps everything in lists (tests, scripts): messages as JSON dicts, rows as
plots.csv text (the same formatting as the file)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from stemflex.daemon.log.topics import JsonTopic
from stemflex.daemon.pipeline.plot_row import PlotRow
from stemflex.daemon.pipeline.sink import sample_messages
from stemflex.daemon.results.plots_csv import csv_row
from stemflex.drivers.chain import SampleColumns


@dataclass
class MemorySink:
    """Keeps every output; ``keep_samples=False`` only counts samples. ``rows`` are formatted
    plots.csv rows, ``plot_rows`` the typed ones."""

    keep_samples: bool = True
    messages: list[tuple[str, dict[str, Any], int]] = field(default_factory=list)
    plot_rows: list[PlotRow] = field(default_factory=list)
    rows: list[dict[str, str]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    mcap_file: str = ""

    def emit(self, topic: JsonTopic, message: dict[str, Any], log_time_ns: int) -> None:
        self.counts[topic.name] = self.counts.get(topic.name, 0) + 1
        if self.keep_samples or not topic.name.startswith("/samples/"):
            self.messages.append((topic.name, message, log_time_ns))

    def emit_samples(
        self, topic: JsonTopic, key: str, names: Sequence[str], cols: SampleColumns, log_time_ns: np.ndarray,
        first: int, end: int,
    ) -> None:  # fmt: skip
        if not self.keep_samples:
            self.counts[topic.name] = self.counts.get(topic.name, 0) + end - first
            return
        for message, log_t in sample_messages(key, names, cols, log_time_ns, first, end):
            self.emit(topic, message, log_t)

    def plot_finished(self, row: PlotRow) -> None:
        self.plot_rows.append(row)
        self.rows.append(csv_row(row))

    def on_topic(self, name: str) -> list[dict[str, Any]]:
        return [m for t, m, _ in self.messages if t == name]
