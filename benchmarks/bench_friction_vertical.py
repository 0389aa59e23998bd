"""Would a bar that also measures its vertical force tell the friction apart? (`solver/friction_fit.py`)

The plots and sessions are the virtual wheat field's (`field.design.make_field` with `WHEAT` and the
seed: the plots of `stemflex field make --crop wheat --stems 5 8 --seed S`, with their sessions'
noise). Per plot the reference's first cycle of the plot's own row (each stem's base, length, EI
and masses, the plot's friction; `simulate_uneven_row`, first stem only, 10 segments as the field)
gives Fx and the stems' vertical force on the bar Fy. Both are sampled as the emulator plays a plot
(400 samples a second at the plot's bar speed), each with the session's gaussian noise (a second
load-cell axis of the same quality), up to the reference's own first slip. The fit knows what the
daemon knows (the declared mean length, spacing, bar height, t, the weighed masses) and is run
twice on the same samples: Fx alone (today's cart) and Fx with Fy. Its EI guess is the plot's true
mean EI.

Printed: per plot the true and both fitted mu, the front stem's length against the mean; over the
plots the median, 90th percentile and largest |mu error|, the bias, the plots at the grid's end.
With ``--scores FIELD/scores.json`` (a scored wheat field of the same seed: `stemflex field score`)
also the EI each fitted mu gives, interpolated per plot in ln EI between that field's replays at
mu 0, 0.15 and the plot's true mu (the peaks' EI is close to linear in ln EI over mu: docs/hifi.md),
scored against the plot's true mean EI like the field's table.

What it leaves out: the reader's first slip (here the reference's own), the zero's drift, the
encoder's steps; it measures the fit, not the chain.

    nice python benchmarks/bench_friction_vertical.py --seed 2026 --plots 40 --jobs 2 \
        [--scores FIELD/scores.json]      (about 20-60 s of CPU a plot on this machine)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr
from stemflex.daemon.field.design import WHEAT, FieldPlot, make_field
from stemflex.solver.friction_fit import DeclaredRow, fit_friction
from stemflex.solver.hifi_row import simulate_uneven_row
from stemflex.solver.loads import StemLoads

RATE_HZ = 400.0  # the field's recording rate (`field.live.RATE_HZ`)
SEGMENTS, STEP_MM = 10, 8.0  # the field's reference mesh and largest bar step
FITS = ("Fx", "Fx+Fy")


def first_cycle_mm(plot: FieldPlot) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The reference's first cycle of the plot's own row: (travel from stem 0's base mm, Fx N, Fy N,
    first slip mm)."""
    sim = simulate_uneven_row(plot.x_mm, plot.length_mm, plot.ei_n_mm2, plot.height_mm, segments=SEGMENTS,
                              max_step_mm=STEP_MM, head_mass_g=plot.head_mass_g, stem_mass_g=plot.stem_mass_g,
                              bar_friction=plot.bar_friction, first_only=True)  # fmt: skip
    return sim.x_mm, sim.fx_n, sim.fy_n, float(sim.slip_x_mm[0])


def one_plot(plot: FieldPlot, noise_n: float, seed: int) -> dict[str, object]:
    """Both fits of one plot's sampled first cycle (or the error that stopped it)."""
    t0 = time.process_time()
    try:
        x, fx, fy, slip = first_cycle_mm(plot)
    except Exception as exc:  # a row the reference cannot follow is reported, not fitted
        return {"plot": plot.plot_id, "error": f"{type(exc).__name__}: {exc}"}
    xs = np.arange(0.0, slip, plot.speed_mm_s / RATE_HZ)
    rng = np.random.default_rng(seed)
    f = np.interp(xs, x, fx) + rng.normal(0.0, noise_n, xs.size)
    g = np.interp(xs, x, fy) + rng.normal(0.0, noise_n, xs.size)
    row = DeclaredRow(round(plot.mean_length_mm), plot.height_mm, round(plot.mean_spacing_mm, 1), plot.stems)
    kw = {"slip_x_mm": slip, "ei_guess_n_mm2": plot.truth_ei_n_mm2,
          "loads": StemLoads(plot.declared_head_mass_g, plot.declared_stem_mass_g)}  # fmt: skip
    out: dict[str, object] = {"plot": plot.plot_id, "mu": plot.bar_friction, "t": plot.stems,
                              "l1": plot.length_mm[0] / plot.mean_length_mm,
                              "noise_of_peak": noise_n / float(fx.max())}  # fmt: skip
    for name, fy_n in zip(FITS, (None, g), strict=True):
        r = fit_friction(xs, f, row, fy_n=fy_n, **kw)  # type: ignore[arg-type]
        out[name] = {"mu": r.mu, "se": r.mu_se, "edge": bool(r.edge), "error": r.error}
    out["cpu_s"] = time.process_time() - t0
    return out


def ei_at(scores: dict[str, dict[str, float]], pid: str, mu_true: float, mu: float) -> float:
    """EI of the field's replays at mu, per plot linear in ln EI through mu 0, 0.15 and the true mu."""
    pts = sorted({(0.0, scores["loads_hifi_mu0"].get(pid)), (0.15, scores["loads_hifi_mu_cal"].get(pid)),
                  (round(mu_true, 6), scores["loads_hifi_mu_true"].get(pid))})  # fmt: skip
    pts = [(m, e) for m, e in pts if e and math.isfinite(e) and e > 0]
    if len(pts) < 2:
        return math.nan
    m, e = np.array([p[0] for p in pts]), np.log([p[1] for p in pts])
    if mu <= m[0] or mu >= m[-1]:  # beyond the points: the nearest two's line
        i = 0 if mu <= m[0] else m.size - 2
        return math.exp(e[i] + (e[i + 1] - e[i]) / (m[i + 1] - m[i]) * (mu - m[i]))
    return math.exp(float(np.interp(mu, m, e)))


def report(rows: list[dict], scores_path: Path | None) -> None:
    ok = [r for r in rows if "error" not in r]
    print(f"\n{len(ok)} of {len(rows)} plots fitted by the reference's first cycle")
    print("| fit | plots | median abs. mu error | p90 | max | bias | at the grid's end | errors |")
    print("|---|---|---|---|---|---|---|---|")
    for name in FITS:
        got = [r for r in ok if not r[name]["error"]]
        e = np.array([r[name]["mu"] - r["mu"] for r in got])
        edge = sum(r[name]["edge"] for r in got)
        print(f"| {name} | {e.size} | {np.median(np.abs(e)):.3f} | {np.percentile(np.abs(e), 90):.3f} "
              f"| {np.abs(e).max():.3f} | {e.mean():+.3f} | {edge} | {len(ok) - e.size} |")  # fmt: skip
    if scores_path is None:
        return
    data = json.loads(scores_path.read_text())
    scores, truth = data["ei"], data["truth"]
    print("\nEI at each fitted mu (the field's replays interpolated per plot), against the true mean EI:")
    print("| friction | plots | median abs. EI error % | p90 % | bias % | Spearman |")
    print("|---|---|---|---|---|---|")
    cases = {"true": lambda r: r["mu"], "calibrated 0.15": lambda r: 0.15}
    for name in FITS:  # a fit at the grid's end or failed keeps the calibrated value, as the daemon does
        cases[f"fitted, {name}"] = lambda r, n=name: (r[n]["mu"] if not r[n]["error"] and not r[n]["edge"]
                                                      else 0.15)  # fmt: skip
    for name, mu_of in cases.items():
        pairs = np.array([(ei_at(scores, r["plot"], r["mu"], mu_of(r)), truth[r["plot"]]) for r in ok
                          if r["plot"] in truth])  # fmt: skip
        pairs = pairs[np.isfinite(pairs[:, 0])]
        e = 100.0 * (pairs[:, 0] / pairs[:, 1] - 1.0)
        rho = float(spearmanr(pairs[:, 0], pairs[:, 1])[0])
        print(f"| {name} | {e.size} | {np.median(np.abs(e)):.2f} | {np.percentile(np.abs(e), 90):.2f} "
              f"| {e.mean():+.2f} | {rho:.3f} |")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--plots", type=int, default=10, help="the field's first N plots")
    ap.add_argument("--field-plots", type=int, default=100, help="the field's size (its draw)")
    ap.add_argument("--stems", type=int, nargs=2, default=(5, 8), help="the field's stems per plot")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--scores", type=Path, help="a scored wheat field's scores.json (same seed)")
    args = ap.parse_args()
    spec = dataclasses.replace(WHEAT, stems=tuple(args.stems))
    sessions = make_field(args.field_plots, args.seed, spec=spec, prefix="W")
    todo = [(p, s.noise_n, s.seed + k) for s in sessions for k, p in enumerate(s.plots)][: args.plots]
    t0 = time.perf_counter()
    print("| plot | t | l_1 / mean | noise / peak | true mu | Fx | Fx+Fy | CPU s |")
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    with ProcessPoolExecutor(args.jobs) as pool:
        for r in pool.map(one_plot, *zip(*todo, strict=True)):
            rows.append(r)
            if "error" in r:
                print(f"| {r['plot']} | {r['error']} |", flush=True)
                continue
            cell = {n: f"{r[n]['mu']:.3f}{' (edge)' if r[n]['edge'] else ''} {r[n]['error']}".strip()
                    + f" (se {r[n]['se']:.3f})" for n in FITS}  # fmt: skip
            print(f"| {r['plot']} | {r['t']} | {r['l1']:.3f} | {r['noise_of_peak']:.3f} | {r['mu']:.3f} "
                  f"| {cell['Fx']} | {cell['Fx+Fy']} | {r['cpu_s']:.0f} |", flush=True)  # fmt: skip
    report(rows, args.scores)
    print(f"\nwall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
