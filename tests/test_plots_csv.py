"""plots.csv on real files: fixed columns, fsynced appends, never half a row, never a plot twice."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from stemflex.daemon.results.plots_csv import COLUMNS, PlotsCsv, format_float, iso_utc, read_rows


def row(plot_id: str, start: str = "2026-06-01T09:00:00.000Z", **extra: str) -> dict[str, str]:
    r = {c: "" for c in COLUMNS}
    r.update(plot_id=plot_id, start_time=start, end_time=start, ei_n_mm2="63000.0", flags="")
    r.update(extra)
    return r


def test_header_and_rows_in_the_documented_order(tmp_path: Path) -> None:
    path = tmp_path / "plots.csv"
    plots = PlotsCsv(path)
    assert plots.append(row("A1", rep="1"))
    assert plots.append(row("A2", rep="2", note='has "quotes", a comma'))
    with open(path, newline="") as f:
        lines = list(csv.reader(f))
    assert lines[0] == [*COLUMNS, "rep", "note"]
    assert [r[0] for r in lines[1:]] == ["A1", "A2"]
    rows = read_rows(path)
    assert rows[0]["rep"] == "1" and rows[0]["note"] == ""  # widened: the older row gets an empty cell
    assert rows[1]["note"] == 'has "quotes", a comma'


def test_a_plot_is_never_written_twice_even_across_reopening(tmp_path: Path) -> None:
    path = tmp_path / "plots.csv"
    plots = PlotsCsv(path)
    assert plots.append(row("A1"))
    before = path.read_bytes()
    assert not plots.append(row("A1", ei_n_mm2="1.0"))
    assert plots.duplicates == 1
    again = PlotsCsv(path)
    assert not again.append(row("A1"))
    assert path.read_bytes() == before
    # the same plot id measured again later is a new plot (its own start time)
    assert again.append(row("A1", start="2026-06-01T10:00:00.000Z"))
    assert len(read_rows(path)) == 2


def test_a_torn_last_row_is_cut_off_when_opened(tmp_path: Path) -> None:
    path = tmp_path / "plots.csv"
    PlotsCsv(path).append(row("A1"))
    complete = path.read_bytes()
    with open(path, "ab") as f:  # a power cut in the middle of the next row
        f.write(b"A2,2026-06-01T09:05:00.000Z,2026-06-01T09:0")
    plots = PlotsCsv(path)
    assert plots.torn_bytes == len(b"A2,2026-06-01T09:05:00.000Z,2026-06-01T09:0")
    assert path.read_bytes() == complete
    assert plots.append(row("A2"))
    assert [r["plot_id"] for r in read_rows(path)] == ["A1", "A2"]


def test_another_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "plots.csv"
    path.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(ValueError, match=r"not a stemflex plots\.csv"):
        PlotsCsv(path)


WRITER = textwrap.dedent(
    """
    import sys
    from stemflex.daemon.results.plots_csv import COLUMNS, PlotsCsv
    plots = PlotsCsv(sys.argv[1])
    big = "x" * 100_000  # long rows: a kill is likely to land inside a write
    i = 0
    while True:
        r = {c: "" for c in COLUMNS}
        r.update(plot_id=f"P{i}", start_time=f"T{i}", comment=big)
        if plots.append(r):
            print(f"P{i}", flush=True)
        i += 1
    """
)


def test_a_killed_writer_leaves_only_whole_rows_and_loses_none_it_reported(tmp_path: Path) -> None:
    path = tmp_path / "plots.csv"
    reported: list[str] = []
    for round_ in range(3):  # kill it three times at different points, restarting on the same file
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None
        wanted = 3 + 2 * round_
        got = 0
        deadline = time.monotonic() + 20
        while got < wanted and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            reported.append(line.strip())
            got += 1
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        reported.extend(line.strip() for line in proc.stdout)  # fsynced before the kill
        assert got == wanted
        plots = PlotsCsv(path)  # what a restart does: torn tail cut, keys loaded
        rows = read_rows(path)
        ids = [r["plot_id"] for r in rows]
        assert len(ids) == len(set(ids))  # never twice
        assert set(reported) <= set(ids)  # nothing that was reported written is lost
        assert all(len(r["comment"]) == 100_000 for r in rows)  # only whole rows
        assert plots.keys() == {(r["plot_id"], r["start_time"]) for r in rows}


def test_formats_are_fixed_and_exact() -> None:
    assert iso_utc(1_780_000_000_123_456_789) == "2026-05-28T20:26:40.123Z"
    assert iso_utc(0) == "1970-01-01T00:00:00.000Z"
    assert format_float(63012.3456, 1) == "63012.3"
    assert format_float(float("nan"), 2) == ""
    assert format_float(None, 2) == ""
    assert format_float(-0.00001, 4) == "0.0000"  # no "-0.0000"
    assert format_float(1.23456789, 4) == "1.2346"
