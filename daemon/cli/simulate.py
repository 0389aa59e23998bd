"""`stemflex simulate`: the high-fidelity reference's force trace of a bar pushed through a row of stems."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np
from stemflex.daemon.cli import CommandError

HELP = "simulate the bar's pass through a row with the large-deflection reference model (Fx, Fy trace)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--length", type=float, required=True, metavar="L", help="stem length l, mm")
    parser.add_argument("--height", type=float, required=True, metavar="H", help="bar height h, mm (< l)")
    parser.add_argument("--spacing", type=float, required=True, metavar="S", help="stem spacing s, mm")
    parser.add_argument("--beams", type=int, required=True, metavar="T", help="stems in the row t")
    parser.add_argument("--ei", type=float, required=True, metavar="X", help="flexural rigidity EI, N*mm^2")
    parser.add_argument(
        "--bar-radius",
        type=float,
        default=0.0,
        metavar="R",
        help="bar radius, mm (default 0: a point bar; at most l/10); x_mm is then the bar's centre",
    )
    parser.add_argument("--segments", type=int, default=None, metavar="N", help="segments per stem (48)")
    parser.add_argument(
        "--step", type=float, default=None, metavar="DX", help="largest bar increment, mm (default l/200)"
    )
    parser.add_argument("-o", "--output", type=Path, metavar="TRACE.csv", help="write x_mm,fx_n,fy_n")
    parser.add_argument("--json", action="store_true", help="print the peaks as one JSON object")


def run(args: argparse.Namespace) -> int:
    from stemflex.solver.hifi_row import DEFAULT_SEGMENTS, MAX_BAR_RADIUS, RowSolveError, simulate_row

    if not 0 < args.height < args.length:
        raise CommandError("the bar height must be between 0 and the stem length")
    if args.spacing <= 0 or args.beams < 1 or args.ei <= 0:
        raise CommandError("spacing and EI must be > 0 and beams >= 1")
    if not 0.0 <= args.bar_radius <= MAX_BAR_RADIUS * args.length:
        raise CommandError(
            f"--bar-radius must be between 0 and {MAX_BAR_RADIUS * args.length:g} mm (l/10), "
            f"got {args.bar_radius:g}"
        )
    segments = DEFAULT_SEGMENTS if args.segments is None else args.segments
    if segments < 4:
        raise CommandError("--segments must be >= 4")
    if args.step is not None and args.step <= 0:
        raise CommandError("--step must be > 0")
    try:
        sim = simulate_row(
            args.length,
            args.height,
            args.spacing,
            args.beams,
            args.ei,
            segments=segments,
            max_step_mm=args.step,
            bar_radius_mm=args.bar_radius,
        )
    except (ValueError, RowSolveError) as exc:
        raise CommandError(str(exc)) from None
    if args.output is not None:
        with args.output.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["x_mm", "fx_n", "fy_n"])
            for x, fx, fy in zip(sim.x_mm, sim.fx_n, sim.fy_n, strict=True):
                writer.writerow([f"{x:.6f}", f"{fx:.6f}", f"{fy:.6f}"])
    summary = {
        "model": "hifi",
        "length_mm": args.length,
        "height_mm": args.height,
        "spacing_mm": args.spacing,
        "beams": args.beams,
        "ei_nmm2": args.ei,
        "bar_radius_mm": args.bar_radius,
        "segments": segments,
        "fx_peaks": [round(float(v), 9) for v in sim.fx_peaks_n],
        "fx_peak_x_mm": [round(float(v), 9) for v in sim.fx_peak_x_mm],
        "f_peaks": [round(float(v), 9) for v in sim.f_peaks_n],
        "in_contact_at_peak": [int(v) for v in sim.in_contact_at_peak],
        "slip_x_mm": [round(float(v), 9) for v in sim.slip_x_mm],
        "fold_slips": list(sim.fold_slips),
    }
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    elif args.output is None or sys.stdout.isatty():
        print("stem  fx_peak_N  f_peak_N  x_at_peak_mm  in_contact")
        for i in range(args.beams):
            print(
                f"{i + 1:4d}  {sim.fx_peaks_n[i]:9.4f}  {sim.f_peaks_n[i]:8.4f}  {sim.fx_peak_x_mm[i]:12.3f}"
                f"  {sim.in_contact_at_peak[i]:10d}"
            )
        if sim.fold_slips:
            print(f"stems that snapped at a fold before their tip reached the bar: {sim.fold_slips}")
    if not np.all(np.isfinite(sim.fx_peaks_n)):
        raise CommandError("a peak could not be computed")
    return 0
