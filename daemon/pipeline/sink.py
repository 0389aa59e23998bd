"""Where the pipeline's outputs go: the PipelineSink protocol and its two usual forms.

Live: MCAP writer + plots.csv (``LogSink``). Replay: a new CSV and optionally a new MCAP (the same
``LogSink`` with another writer, or ``MemorySink`` when only the rows matter).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from stemflex.daemon.log.topics import JsonTopic
from stemflex.drivers.chain import SampleColumns


class PipelineSink(Protocol):
    """What the pipeline writes to. ``log_time_ns`` is host monotonic ns."""

    def emit(self, topic: JsonTopic, message: dict[str, Any], log_time_ns: int) -> None: ...

    def plot_finished(self, row: dict[str, str]) -> None:
        """One plots.csv row (column -> formatted text); ``mcap_file`` may be "" for the sink to fill."""
        ...


class JsonWriter(Protocol):
    """The part of the MCAP LogWriter a LogSink uses."""

    @property
    def current_path(self) -> Path | None: ...

    def write_json(self, topic: JsonTopic, message: dict[str, Any], log_time_ns: int) -> None: ...


class RowWriter(Protocol):
    """The part of PlotsCsv a LogSink uses."""

    def append(self, row: dict[str, str]) -> bool: ...


@dataclass
class MemorySink:
    """Keeps everything in lists (tests, replay to CSV only). ``keep_samples=False`` drops samples."""

    keep_samples: bool = True
    messages: list[tuple[str, dict[str, Any], int]] = field(default_factory=list)
    rows: list[dict[str, str]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    mcap_file: str = ""

    def emit(self, topic: JsonTopic, message: dict[str, Any], log_time_ns: int) -> None:
        self.counts[topic.name] = self.counts.get(topic.name, 0) + 1
        if self.keep_samples or not topic.name.startswith("/samples/"):
            self.messages.append((topic.name, message, log_time_ns))

    def plot_finished(self, row: dict[str, str]) -> None:
        if not row.get("mcap_file"):
            row = {**row, "mcap_file": self.mcap_file}
        self.rows.append(row)

    def on_topic(self, name: str) -> list[dict[str, Any]]:
        return [m for t, m, _ in self.messages if t == name]


class LogSink:
    """Outputs to an MCAP writer, rows to a plots.csv writer; fills ``mcap_file`` with the file name
    the writer is on when the plot ends (the CSV sits in the same data folder)."""

    def __init__(self, writer: JsonWriter | None, plots: RowWriter | None) -> None:
        self.writer = writer
        self.plots = plots

    def emit(self, topic: JsonTopic, message: dict[str, Any], log_time_ns: int) -> None:
        if self.writer is not None:
            self.writer.write_json(topic, message, log_time_ns)

    def plot_finished(self, row: dict[str, str]) -> None:
        if not row.get("mcap_file") and self.writer is not None:
            path = self.writer.current_path
            row = {**row, "mcap_file": os.path.basename(path) if path else ""}
        if self.plots is not None:
            self.plots.append(row)


def sample_messages(
    key: str, names: Sequence[str], cols: SampleColumns, log_time_ns: np.ndarray, first: int, end: int
) -> Iterator[tuple[dict[str, Any], int]]:
    """The JSON messages of samples ``first..end-1`` (``key``: "force_n" or "position_mm") and their
    log times (the host monotonic ns of the record each came with)."""
    times = log_time_ns[cols.record[first:end]].tolist()
    sources = cols.source[first:end].tolist()
    device = cols.device_t_s[first:end].tolist()
    for t, d, v, src, log_t in zip(
        cols.t_s[first:end].tolist(), device, cols.value[first:end].tolist(), sources, times, strict=True
    ):
        yield {"source": names[src], "t_s": t, "device_t_s": None if d != d else d, key: v}, log_t


def emit_samples(
    sink: Any, topic: JsonTopic, key: str, names: Sequence[str], cols: SampleColumns, log_time_ns: np.ndarray,
    first: int, end: int,
) -> None:
    """Samples ``first..end-1`` of ``cols`` to ``sink``: by its ``emit_samples`` if it has one (a
    sink that only counts them need not build a message each), else one ``emit`` per sample."""
    batch_emit = getattr(sink, "emit_samples", None)
    if batch_emit is not None:
        batch_emit(topic, key, names, cols, log_time_ns, first, end)
        return
    for message, log_t in sample_messages(key, names, cols, log_time_ns, first, end):
        sink.emit(topic, message, log_t)
