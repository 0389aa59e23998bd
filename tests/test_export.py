"""export: stored rows equal the live plots.csv without recomputing; samples of a plot."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from replay_support import SAMPLE_NS, Session, record_session
from stemflex.daemon.cli import main as cli_main
from stemflex.daemon.results.plots_csv import read_rows
from stemflex.daemon.results.stored import plot_samples, stored_rows

PLOTS = [("P1", 6, 3.0), ("P2", 7, 2.0)]


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Session:
    return record_session(tmp_path_factory.mktemp("live"), PLOTS)


def test_stored_rows_are_the_live_rows(session: Session, tmp_path: Path) -> None:
    assert stored_rows(session.files) == read_rows(session.plots_csv)
    out = tmp_path / "plots.csv"
    assert cli_main(["export", str(session.files[0]), "--plots", str(out)]) == 0
    assert out.read_bytes() == session.plots_csv.read_bytes()


def test_samples_of_one_plot_start_at_its_start(session: Session, tmp_path: Path) -> None:
    samples = plot_samples(session.files, "P2")
    live = {r["plot_id"]: r for r in read_rows(session.plots_csv)}
    # the synthetic bar moves 150 mm/s, one line every 2 ms: travel grows 0.3 mm a sample, printed
    # to 0.01 inch (0.254 mm) by the device
    steps = samples.travel_mm[1:100] - samples.travel_mm[:99]
    assert samples.travel_mm[0] == pytest.approx(0.0, abs=0.254)
    assert float(steps.mean()) == pytest.approx(150.0 * SAMPLE_NS / 1e9, abs=0.01)
    assert samples.time_s[0] >= 0 and set(samples.plot_id) == {"P2"}
    peaks = [float(v) for v in live["P2"]["fx_peaks_n"].split(";")]
    assert float(samples.force_n.max()) == pytest.approx(max(peaks), abs=0.05)  # 3-decimal force lines
    out = tmp_path / "p2.csv"
    assert cli_main(["export", str(session.files[0]), "--samples", str(out), "--plot", "P2"]) == 0
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == samples.force_n.size
    assert list(rows[0]) == ["time_s", "travel_mm", "force_n", "t_mono_s", "plot_id"]
    assert cli_main(["export", str(session.files[0]), "--samples", str(out), "--plot", "nope"]) == 2
    whole = plot_samples(session.files)
    assert whole.force_n.size > samples.force_n.size and {"", "P1", "P2"} == set(whole.plot_id)
