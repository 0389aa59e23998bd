"""The figure of one plot: force against bar travel, the detected stem peaks, the m peaks used, and
the model's force curve for the solved EI drawn over them (matplotlib, Agg backend: no display).

Everything comes from the log's stored outputs (samples, /peaks, /result), nothing is recomputed
except the model curve (``stemflex.solver.curve.force_curve``), which is shifted along x so its
first peak sits on the first detected one. Units: mm, N, N*mm^2.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stemflex.daemon.results.stored import StoredPlot, plot_samples, stored_plots


@dataclass
class FigureInfo:
    plot_id: str
    samples: int
    peaks: int
    used: int
    ei_n_mm2: float | None
    model_curve: bool
    note: str = ""


def _settings_of(paths: Sequence[Path]) -> dict[str, Any]:
    from stemflex.daemon.log.reader import read_settings_json

    return read_settings_json(paths[0]) or {}


def plot_figure(paths: Sequence[Path], plot_id: str, out: Path, *, dpi: int = 120) -> FigureInfo:
    """Draw plot ``plot_id`` (its last measurement) of the recording ``paths`` into ``out`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plots = stored_plots(paths)
    samples = plot_samples(paths, plot_id, plots)
    plot: StoredPlot = [p for p in plots if p.plot_id == plot_id][-1]
    peaks = plot.peaks or {}
    result = plot.result or {}
    px = np.asarray([v if v is not None else np.nan for v in peaks.get("x_mm") or []], dtype=float)
    pf = np.asarray([v if v is not None else np.nan for v in peaks.get("fx_n") or []], dtype=float)
    used = int(peaks.get("used") or 0)
    fig, ax = plt.subplots(figsize=(9, 4.8))
    ax.plot(samples.position_mm, samples.force_n, lw=0.8, color="0.2", label="measured Fx", zorder=3)
    if px.size:
        ax.plot(px, pf, "o", mfc="none", color="tab:blue", label=f"stem peaks ({px.size})", zorder=4)
        ax.plot(px[:used], pf[:used], "o", color="tab:red", label=f"the m = {used} peaks used", zorder=5)
    ei = result.get("ei_n_mm2")
    note = ""
    drew_model = False
    if ei is not None and px.size:
        solver = _settings_of(paths).get("solver", {})
        beams = result.get("beams") or int(result.get("peaks_found") or px.size)
        try:
            from stemflex.solver.curve import force_curve

            curve = force_curve(
                float(result["length_mm"]), float(result["height_mm"]), float(result["spacing_mm"]),
                int(beams), float(ei),
                force_direction=solver.get("force_direction", "beam_i"),
                height_factor=float(solver.get("height_factor", 1.0)),
            )  # fmt: skip
            shift = float(px[0] - curve.peak_x_mm[0])
            ax.plot(
                curve.x_mm + shift, curve.fx_n, lw=2.5, color="tab:green", label="model, solved EI"
            )
            drew_model = True
        except (ValueError, KeyError) as exc:
            note = f"no model curve: {exc}"
    flags = ", ".join(result.get("flags") or []) or "none"
    ei_text = f"EI {ei:,.0f} N·mm²" if ei is not None else "EI not solved"
    ax.set_title(f"plot {plot_id}: {ei_text}, m = {result.get('m')}, flags: {flags}", fontsize=10)
    ax.set_xlabel("bar position (mm)")
    ax.set_ylabel("horizontal force Fx (N)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    if note:
        ax.text(0.01, 0.98, note, transform=ax.transAxes, va="top", fontsize=8, color="tab:red")
    fig.tight_layout()
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return FigureInfo(plot_id, int(samples.force_n.size), int(px.size), used, ei, drew_model, note)


def figure_json(info: FigureInfo) -> str:
    return json.dumps(info.__dict__)
