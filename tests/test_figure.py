"""figure: a PNG of a plot with its peaks and the model curve for the solved EI."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
from matplotlib.colors import to_rgb
from replay_support import record_session
from stemflex.daemon.cli import main as cli_main
from stemflex.daemon.results.plot_figure import plot_figure
from stemflex.daemon.results.plots_csv import read_rows


def test_figure_draws_peaks_and_model_curve(tmp_path: Path, capsys) -> None:
    s = record_session(tmp_path / "live", [("F1", 6, 3.0)])
    out = tmp_path / "f1.png"
    info = plot_figure(s.files, "F1", out)
    row = read_rows(s.plots_csv)[0]
    assert info.model_curve and info.note == ""
    assert info.peaks == len(row["fx_peaks_n"].split(";")) and info.used == int(row["m"])
    assert f"{info.ei_n_mm2:.1f}" == row["ei_n_mm2"]
    image = mpimg.imread(out)[..., :3]
    assert image.shape[0] > 300 and image.shape[1] > 600

    def pixels_of(rgb: tuple[float, float, float]) -> int:
        return int((np.abs(image - np.asarray(rgb)).max(axis=2) < 0.08).sum())

    assert pixels_of(to_rgb("tab:green")) > 500  # the model curve is drawn
    assert pixels_of(to_rgb("tab:red")) > 50  # and the m peaks used
    assert cli_main(["figure", str(s.files[0]), "--plot", "F1", "-o", str(tmp_path / "cli.png")]) == 0
    assert (tmp_path / "cli.png").stat().st_size > 10_000
    assert cli_main(["figure", str(s.files[0]), "--plot", "nope", "-o", str(tmp_path / "x.png")]) == 2
    assert "no plot 'nope'" in capsys.readouterr().err
