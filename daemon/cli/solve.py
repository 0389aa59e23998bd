"""`stemflex solve`: EI from a peak force or the peak force from EI, one configuration or a CSV batch."""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TextIO

import numpy as np
from stemflex.daemon.cli import CommandError
from stemflex.solver import models
from stemflex.solver.flags import flags_text
from stemflex.solver.prbm import FORCE_DIRECTIONS
from stemflex.solver.result import SolveResult

HELP = "solve the PRBM row model: EI from a peak force (--force/--fx) or the peak force from --ei"

# CSV column / option name -> solve() keyword
LOAD_COLUMNS = {"ei": "ei_nmm2", "force": "f_peak_n", "fx": "fx_peak_n"}
GEOMETRY_COLUMNS = ("length", "height", "spacing")
RESULT_COLUMNS = ("u", "m", "f_peak", "fx_peak", "ei", "k", "theta_deg", "flags", "error")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    one = parser.add_argument_group("one configuration (units: mm, N, N*mm^2)")
    one.add_argument("--length", type=float, metavar="L", help="stem length l, mm")
    one.add_argument("--height", type=float, metavar="H", help="force bar height h, mm")
    one.add_argument("--spacing", type=float, metavar="S", help="stem-to-stem spacing s, mm")
    one.add_argument("--beams", type=int, metavar="T", help="stems in the row t (default: a row long enough)")
    load = one.add_mutually_exclusive_group()
    load.add_argument("--ei", type=float, metavar="X", help="flexural rigidity EI, N*mm^2 (gives the forces)")
    load.add_argument("--force", type=float, metavar="X", help="total peak force F_peak on the bar, N")
    load.add_argument("--fx", type=float, metavar="X", help="horizontal peak force Fx_peak (load cell), N")
    parser.add_argument(
        "--force-direction",
        choices=FORCE_DIRECTIONS,
        default="beam_i",
        help="direction of the force between stems i and i+1: perpendicular to stem i's end (default), "
        "to stem i+1's end, or their mean (paper Table 3)",
    )
    parser.add_argument(
        "--height-factor",
        type=float,
        default=1.0,
        metavar="X",
        help="multiply h by X (paper Sec. 4.2: 1.0085)",
    )
    parser.add_argument(
        "--model", choices=sorted(models.MODELS), default="prbm", help="solver model (default: prbm)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    batch = parser.add_argument_group("batch")
    batch.add_argument(
        "--batch",
        type=Path,
        metavar="IN.csv",
        help="one configuration per row: columns length,height,spacing[,beams][,height_factor] and one of "
        "ei|force|fx; other columns are copied to the output",
    )
    batch.add_argument("-o", "--output", type=Path, metavar="OUT.csv", help="batch output (default: stdout)")


def run(args: argparse.Namespace) -> int:
    if args.batch is not None:
        return _run_batch(args)
    missing = [f"--{n}" for n in GEOMETRY_COLUMNS if getattr(args, n) is None]
    if missing:
        raise CommandError(f"missing {', '.join(missing)} (or give --batch IN.csv)")
    given = [(opt, LOAD_COLUMNS[opt]) for opt in LOAD_COLUMNS if getattr(args, opt) is not None]
    if not given:
        raise CommandError("give one of --ei, --force, --fx")
    opt, keyword = given[0]
    try:
        result = models.solve(
            args.model,
            length_mm=args.length,
            height_mm=args.height,
            spacing_mm=args.spacing,
            beams=args.beams,
            force_direction=args.force_direction,
            height_factor=args.height_factor,
            **{keyword: getattr(args, opt)},
        )
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    row = result.row(0)
    row["model"] = args.model
    values = (result.f_peak_n[0], result.fx_peak_n[0], result.ei_nmm2[0], result.k_nmm[0])
    if any(math.isinf(v) for v in values):
        raise CommandError("the result overflows (an infinite force or EI): inputs outside the model's range")
    if args.json:
        print(json.dumps(row, allow_nan=False))
    else:
        print(format_table(result, args.model))
    return 0


def format_table(result: SolveResult, model: str) -> str:
    """The human-readable report of row 0."""
    r = result.row(0)
    beams = _count(r["beams"], "stem") if r["beams"] else "row long enough"
    lines = [
        f"{model.upper()}, {beams}: l = {r['length']:g} mm, h = {r['height']:g} mm"
        + (f" (x {r['height_factor']:g})" if r["height_factor"] != 1 else "")
        + f", s = {r['spacing']:g} mm, force direction {r['force_direction']}",
        f"u = {_count(r['u'], 'stem')} in contact at the first stem's maximum deflection"
        + (f"; m = {_count(r['m'], 'peak')} equal to F_peak" if r["m"] is not None else ""),
        f"F_peak = {_fmt(r['f_peak'])} N   Fx_peak = {_fmt(r['fx_peak'])} N   "
        f"EI = {_fmt(r['ei'], '.6g')} N*mm^2   K = {_fmt(r['k'], '.5g')} N*mm/rad",
    ]
    stems = min(r["u"] or 0, len(r["theta_deg"]))
    if not any(v is not None for v in r["theta_deg"][:stems]):  # a model without per-stem states
        lines.append(f"no per-stem angles and forces: the {model} model gives the row's peak only")
        stems = 0
    else:
        lines.append("stem  Theta(deg)  theta_o(deg)       n   gamma   x(mm)   d(mm)  F_in(N)")
    for i in range(stems):
        lines.append(
            f"{i + 1:4d}  {_fmt(r['theta_deg'][i], '10.3f')}  {_fmt(r['theta_o_deg'][i], '12.3f')}  "
            f"{_fmt(r['n'][i], '6.3f')}  {_fmt(r['gamma'][i], '6.4f')}  {_fmt(r['x_mm'][i], '6.2f')}  "
            f"{_fmt(r['d_mm'][i], '6.2f')}  {_fmt(r['contact_force'][i], '7.4f')}"
        )
    lines.append("flags: " + (", ".join(r["flags"]) or "none"))
    return "\n".join(lines)


def _count(k: int, noun: str) -> str:
    return f"{k} {noun}" + ("" if k == 1 else "s")


def _fmt(value: float | None, spec: str = ".4g") -> str:
    return "nan" if value is None else format(value, spec)


@contextmanager
def _open_output(path: Path | None) -> Iterator[TextIO]:
    if path is None or str(path) == "-":
        yield sys.stdout
        return
    try:
        with path.open("w", newline="", encoding="utf-8") as fh:
            yield fh
    except OSError as exc:
        raise CommandError(f"cannot write {path}: {exc.strerror}") from None


def _parse_column(rows: list[dict[str, str]], name: str, errors: list[str], *, blank: float) -> np.ndarray:
    """Floats of column `name`; a non-number gives NaN and that row's error text (first error kept)."""
    out = np.full(len(rows), np.nan)
    for i, row in enumerate(rows):
        text = (row.get(name) or "").strip()
        if not text:
            out[i] = blank
            continue
        try:
            out[i] = float(text)
        except ValueError:
            if not errors[i]:
                errors[i] = f"{name}: not a number: {text!r}"
    return out


def _result_columns(
    result: SolveResult, bad_parse: np.ndarray, parse_errors: list[str]
) -> dict[str, list[str]]:
    """CSV text of every result column, built from the arrays (not row by row through `row()`)."""
    n = len(result)
    failed = ~result.ok | bad_parse
    columns: dict[str, list[str]] = {}
    for name, values in (
        ("f_peak", result.f_peak_n),
        ("fx_peak", result.fx_peak_n),
        ("ei", result.ei_nmm2),
        ("k", result.k_nmm),
    ):
        columns[name] = [
            "" if bad or v != v else f"{v:.12g}" for v, bad in zip(values.tolist(), failed, strict=True)
        ]
    columns["u"] = ["" if bad else str(v) for v, bad in zip(result.u.tolist(), failed, strict=True)]
    columns["m"] = ["" if bad or v < 0 else str(v) for v, bad in zip(result.m.tolist(), failed, strict=True)]
    degrees = np.degrees(result.theta_rad).tolist()
    columns["theta_deg"] = [
        "" if failed[i] else ";".join(f"{v:.6g}" for v in degrees[i][: result.u[i]]) for i in range(n)
    ]
    texts: dict[int, str] = {}
    columns["flags"] = [
        "" if failed[i] else texts.setdefault(f, flags_text(f)) for i, f in enumerate(result.flags.tolist())
    ]
    columns["error"] = [parse_errors[i] if bad_parse[i] else str(result.error[i]) for i in range(n)]
    return columns


def _run_batch(args: argparse.Namespace) -> int:
    try:
        with args.batch.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.DictReader(fh)
            header = [h.strip() for h in (reader.fieldnames or [])]
            reader.fieldnames = header
            rows = list(reader)
    except OSError as exc:
        raise CommandError(f"cannot read {args.batch}: {exc.strerror}") from None
    except csv.Error as exc:
        raise CommandError(f"{args.batch}: not a readable CSV file: {exc}") from None
    missing = [c for c in GEOMETRY_COLUMNS if c not in header]
    loads = [c for c in LOAD_COLUMNS if c in header]
    if missing:
        raise CommandError(
            f"{args.batch}: missing column(s) {', '.join(missing)} (header: {','.join(header)})"
        )
    if len(loads) != 1:
        raise CommandError(
            f"{args.batch}: needs exactly one of the columns ei, force, fx "
            f"(found: {', '.join(loads) or 'none'})"
        )
    load = loads[0]
    errors = [""] * len(rows)
    cols = {name: _parse_column(rows, name, errors, blank=np.nan) for name in (*GEOMETRY_COLUMNS, load)}
    beams = _parse_column(rows, "beams", errors, blank=0.0) if "beams" in header else np.zeros(len(rows))
    factor = (
        _parse_column(rows, "height_factor", errors, blank=args.height_factor)
        if "height_factor" in header
        else np.full(len(rows), args.height_factor)
    )
    bad_parse = np.array([bool(e) for e in errors], dtype=bool)
    if rows:
        try:
            result = models.solve(
                args.model,
                length_mm=cols["length"],
                height_mm=cols["height"],
                spacing_mm=cols["spacing"],
                beams=beams,
                force_direction=args.force_direction,
                height_factor=factor,
                errors="mark",
                **{LOAD_COLUMNS[load]: cols[load]},
            )
        except ValueError as exc:
            raise CommandError(str(exc)) from None
    extra = [c for c in RESULT_COLUMNS if c not in header]
    columns = _result_columns(result, bad_parse, errors) if rows else {}
    failed = sum(bool(e) for e in columns.get("error", []))
    with _open_output(args.output) as out:
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow([*header, *extra])
        for i, src in enumerate(rows):
            writer.writerow([src.get(c, "") for c in header] + [columns[c][i] for c in extra])
    if failed:
        print(
            f"stemflex solve: {failed} of {len(rows)} row(s) not solved (see the error column)",
            file=sys.stderr,
        )
    return 0
