"""The live path on the reference model's traces: the SOCEM emulator on a pty plays 12 reference traces
(tests/data/reference_traces.npz: 8 stems, l = 180 mm, EI = 63,000 N*mm^2) with 0.02 N of noise into
`stemflex run` in exact mode, plots started with their geometry and t = 8 on the control socket.

Geometries: every bar height of the reference table (h/l 0.60 ... 0.878, deep to shallow) in a dense
(s = 10.4 mm: folds at h/l 0.6 and 0.7, jumps up at the slip, stems taking over at the same force)
and a sparse row (s = 40 mm: rounded maxima well before the slip at deep bars, saw-tooth at shallow).
The bar travels at 200 mm/s and the device prints 1000 lines/s: a sample every 0.2 mm.

Every stem is found. Tolerance, as an error budget of two parts that add (EI is proportional to the
force exact mode is fed):
- the reader's: exact-mode EI within 1 % of exact mode fed the reference's own maxima (the issue's
  target; the mean of the first m maxima is off by at most 0.61 % offline, 18 geometries at 30
  phases of the sample grid at 0.2 mm, as tests/test_stem_cycles.py samples them: half a sample of
  a saw-tooth's steep flank);
- the table's: exact mode fed the reference's own maxima is off the reference's EI by its
  interpolation between nodes (computed here; within 0.83 % on the validation grid, docs/hifi.md).
Together: exact-mode EI within 1 % of the reference's EI (the issue's target), asserted too.
"""

from __future__ import annotations

import numpy as np
import pytest
import reference_traces
from reference_session import play, started
from stemflex.daemon.replay.reprocess import SettingsChange, replay_recording
from stemflex.solver import models

NAMES = [f"h{h:.3f}_s{s:.1f}" for s in (10.4, 40.0) for h in (0.60, 0.70, 0.75, 0.80, 0.85, 0.878)]
SETTINGS = '[plots]\nidle_end_s = 0\n[solver]\nmodel = "hifi"\nestimator = "peaks"\n'
READER_TOLERANCE = 0.01  # the reader's share of the EI error (see above)


def _exact_ei_of_the_true_maxima(p: reference_traces.ReferenceTrace) -> float:
    """Exact mode fed the mean of the reference's own first m maxima: the table's share alone."""
    g = {"length_mm": p.length_mm, "height_mm": p.height_mm, "spacing_mm": p.spacing_mm, "stems": p.stems}
    m = int(models.solve("hifi", ei_n_mm2=1.0, **g).m[0])
    return float(models.solve("hifi", fx_peak_n=float(np.mean(p.peak_fx_n[:m])), **g).ei_n_mm2[0])


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory):
    plots = [reference_traces.load(n) for n in NAMES]
    return plots, play(
        tmp_path_factory.mktemp("reference"),
        [started(p) for p in plots],
        SETTINGS,
        noise_n=0.02,
        seed=3,
        speed_mm_s=400.0,
        rate_hz=2000.0,
    )


def test_every_stem_and_exact_mode_ei_within_one_percent(session) -> None:
    plots, live = session
    assert list(live.rows) == NAMES
    for p in plots:
        row = live.rows[p.name]
        assert (row["model"], row["estimator"], row["beams"]) == ("hifi", "peaks", "8"), row
        maxima = [float(v) for v in row["fx_max_peaks_n"].split(";")]
        releases = row["fx_release_peaks_n"].split(";")
        assert len(maxima) == len(releases), row
        assert len(maxima) == p.stems, (p.name, maxima)
        assert row["fx_peaks_n"] == row["fx_max_peaks_n"]  # exact mode is fed the maxima
        ei = float(row["ei_n_mm2"])
        table_ei = _exact_ei_of_the_true_maxima(p)
        # within 1 % of the table's own answer, so within (1 + 1 %) (1 + its error) of the reference
        assert abs(ei / table_ei - 1) <= READER_TOLERANCE, (p.name, ei, table_ei, p.ei_n_mm2)
        # and, reader and table together, within the 1 % of the reference's own EI
        assert abs(ei / p.ei_n_mm2 - 1) <= 0.01, (p.name, ei, table_ei, p.ei_n_mm2)
        assert row["fit_residual"] == ""  # no whole-trace fit with the peaks estimator


def test_the_log_replays_to_the_live_rows_and_feeds_the_prbm_the_release(session) -> None:
    _, live = session
    same = replay_recording([live.mcap])
    assert {r["plot_id"]: r for r in same.rows} == live.rows
    prbm = {
        r["plot_id"]: r
        for r in replay_recording([live.mcap], SettingsChange(sets=("solver.model=prbm",))).rows
    }
    for name, row in prbm.items():
        assert row["model"] == "prbm"
        assert row["fx_peaks_n"] == row["fx_release_peaks_n"] == live.rows[name]["fx_release_peaks_n"]


def test_the_default_fits_the_whole_trace_in_exact_mode(session) -> None:
    """The same log replayed with the default estimator (auto: the whole-trace fit where exact mode
    solves the plot): every plot fitted, EI of the trace's own reference."""
    plots, live = session
    change = SettingsChange(sets=("solver.estimator=auto",))
    fitted = {r["plot_id"]: r for r in replay_recording([live.mcap], change).rows}
    for p in plots:
        row = fitted[p.name]
        assert (row["model"], row["estimator"]) == ("hifi", "trace"), row
        # the 1 %: measured -0.20 ... +0.25 % on these 12 plots
        assert abs(float(row["ei_n_mm2"]) / p.ei_n_mm2 - 1) <= 0.01, (p.name, row["ei_n_mm2"])
        assert float(row["fit_residual"]) <= 0.05 and "trace_unexplained" not in row["flags"], row
