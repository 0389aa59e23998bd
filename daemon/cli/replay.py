"""`stemflex replay FILE.mcap [FILE ...]`: reprocess recorded sessions through the live pipeline."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import IO, TYPE_CHECKING

from stemflex.daemon.cli import CommandError

if TYPE_CHECKING:
    from stemflex.daemon.replay.reprocess import SettingsChange

HELP = "reprocess MCAP logs through the same pipeline as live (recorded settings, or changed ones)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", type=Path, metavar="FILE", help="MCAP logs (rotated files chain)")
    parser.add_argument("--config", type=Path, help="TOML settings merged over the recorded ones")
    parser.add_argument(
        "--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
        help="change one setting, dotted key (plots.length_mm=190, solver.model=hifi); repeatable",
    )
    parser.add_argument(
        "--override", dest="overrides", action="append", default=[], metavar="[PLOT_ID:]KEY=VALUE",
        help="replace a plot's recorded geometry (length_mm, height_mm, spacing_mm, beams); repeatable",
    )
    parser.add_argument("-o", "--output", type=Path, help="plots.csv to write (default: standard output)")
    parser.add_argument(
        "--mcap-dir", type=Path, metavar="DIR",
        help="also write a new log per recording here: its inputs and the reprocessed outputs",
    )
    parser.add_argument("--jobs", "-j", type=int, default=1, help="recordings replayed in parallel")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")
    parser.add_argument("--summary-json", type=Path, help="also write the summary as JSON to this file")
    parser.add_argument(
        "--realtime", action="store_true",
        help="replay paced by the recorded timestamps into a live service (as if the devices were there)",
    )
    parser.add_argument("--rate", type=float, default=1.0, help="with --realtime: speed factor (2 = twice)")
    parser.add_argument("--data-dir", type=Path, help="with --realtime: the service's data folder")
    parser.add_argument("--socket", type=Path, help="with --realtime: the service's control socket")
    parser.add_argument(
        "--no-control", action="store_true", help="with --realtime: do not replay the recorded plot commands"
    )


class ProgressBar:
    """One self-rewriting line on stderr: percent of bytes, MB/s; silent when not a terminal."""

    def __init__(self, total_bytes: int, stream: IO[str] | None = None, enabled: bool | None = None) -> None:
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.total = max(total_bytes, 1)
        self.done = 0
        self.started = time.perf_counter()
        self._last_draw = 0.0

    def __call__(self, nbytes: int) -> None:
        self.done += nbytes
        now = time.perf_counter()
        if self.enabled and (now - self._last_draw >= 0.1 or self.done >= self.total):
            self._last_draw = now
            self._draw(now)

    def _draw(self, now: float) -> None:
        frac = min(self.done / self.total, 1.0)
        width = 30
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        rate = self.done / max(now - self.started, 1e-9) / 1e6
        self.stream.write(f"\rreplay [{bar}] {frac * 100:5.1f}% {rate:6.1f} MB/s")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self._draw(time.perf_counter())
            self.stream.write("\n")
            self.stream.flush()


def _summary(results: list, seconds: float) -> dict:
    files = []
    flags: dict[str, int] = {}
    for r in results:
        for row in r.rows:
            for flag in filter(None, row.get("flags", "").split(";")):
                flags[flag] = flags.get(flag, 0) + 1
        files.append(
            {
                "files": [str(p) for p in r.files],
                "plots": len(r.rows),
                "raw_records": r.records,
                "inputs": r.inputs,
                "seconds": round(r.seconds, 3),
                "damaged": r.damaged,
                "reports": [rep.summary() for rep in r.reports if not rep.ok],
                "rejected": r.pipeline.get("rejected", {}),
                "error": r.error,
                "new_logs": [str(p) for p in r.new_logs],
            }
        )
    records = sum(r.records for r in results)
    busy = sum(r.seconds for r in results)
    return {
        "recordings": len(results),
        "plots": sum(len(r.rows) for r in results),
        "raw_records": records,
        "seconds": round(seconds, 3),
        "records_per_s": round(records / busy) if busy > 0 else None,  # while replaying (no start-up)
        "flags": dict(sorted(flags.items())),
        "failed": sum(1 for r in results if r.error),
        "damaged": sum(1 for r in results if r.damaged),
        "per_recording": files,
    }


def _print_summary(summary: dict) -> None:
    err = sys.stderr
    for rec in summary["per_recording"]:
        name = ", ".join(Path(f).name for f in rec["files"])
        state = "FAILED: " + rec["error"] if rec["error"] else ("damaged" if rec["damaged"] else "ok")
        counts = f"{rec['plots']} plots, {rec['raw_records']} raw records, {rec['seconds']:.2f} s"
        print(f"{name}: {counts}, {state}", file=err)
        for text in rec["reports"]:
            print("  " + text.replace("\n", "\n  "), file=err)
        if rec["rejected"]:
            rejected = ", ".join(f"{k} {v}" for k, v in rec["rejected"].items())
            print(f"  rejected records: {rejected}", file=err)
    rate = summary["records_per_s"]
    print(
        f"replayed {summary['recordings']} recordings: {summary['plots']} plots, "
        f"{summary['raw_records']} raw records in {summary['seconds']:.2f} s ({rate} records/s); "
        f"flags: {', '.join(f'{k} {v}' for k, v in summary['flags'].items()) or 'none'}",
        file=err,
    )


def run(args: argparse.Namespace) -> int:
    from stemflex.daemon.cli._files import EXIT_DAMAGED, check_all
    from stemflex.daemon.replay.reprocess import (
        ReplaySettingsError,
        SettingsChange,
        group_recordings,
        parse_overrides,
        replay_many,
        write_rows_csv,
    )

    check_all(args.files)
    if args.config is not None and not args.config.is_file():
        raise CommandError(f"no such settings file: {args.config}")
    if args.jobs < 1:
        raise CommandError("--jobs must be at least 1")
    change = SettingsChange(args.config, tuple(args.sets), tuple(args.overrides))
    try:
        parse_overrides(change.overrides)
    except ReplaySettingsError as exc:
        raise CommandError(str(exc)) from None
    if args.realtime:
        return _realtime(args, change)
    recordings = group_recordings(args.files)
    total = sum(f.stat().st_size for f in args.files)
    progress = ProgressBar(total, enabled=False if args.no_progress else None)
    started = time.perf_counter()
    try:
        if args.mcap_dir is not None:
            args.mcap_dir.mkdir(parents=True, exist_ok=True)
        results = replay_many(recordings, change, args.jobs, progress, args.mcap_dir)
    except ReplaySettingsError as exc:
        raise CommandError(str(exc)) from None
    finally:
        progress.close()
    seconds = time.perf_counter() - started
    rows = [row for r in results for row in r.rows]
    _check_override_targets(change.overrides, rows)
    if args.output is not None:
        write_rows_csv(rows, args.output)
    else:
        try:
            from stemflex.daemon.results.plots_csv import write_rows

            write_rows(rows, sys.stdout)
            sys.stdout.flush()
        except BrokenPipeError:  # piped into `head`: the reader left
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    summary = _summary(results, seconds)
    _print_summary(summary)
    if args.summary_json is not None:
        args.summary_json.write_text(json.dumps(summary, indent=2) + "\n")
    if summary["failed"]:
        return 1
    return EXIT_DAMAGED if summary["damaged"] else 0


def _check_override_targets(items: tuple[str, ...], rows: list[dict[str, str]]) -> None:
    """An override naming a plot that is not in the replayed logs is an error, not a silent no-op."""
    from stemflex.daemon.replay.reprocess import parse_overrides

    plot_ids = {row.get("plot_id") for row in rows}
    missing = sorted({t for t, _, _ in parse_overrides(items) if t is not None and t not in plot_ids})
    if missing:
        known = ", ".join(sorted(p for p in plot_ids if p)[:10]) or "none"
        raise CommandError(
            f"--override for plots not in the log: {', '.join(missing)} (plots replayed: {known}); "
            "no CSV was written"
        )


def _realtime(args: argparse.Namespace, change: SettingsChange) -> int:
    """Run the live service with the recorded sources played back at their recorded pace."""
    from stemflex.daemon.replay.realtime_source import replay_sources
    from stemflex.daemon.replay.reprocess import ReplaySettingsError, replay_settings

    if len(args.files) != 1:
        raise CommandError("--realtime plays one file")
    if args.rate <= 0:
        raise CommandError("--rate must be positive")
    from stemflex.daemon.log.reader import read_settings_json

    path = args.files[0]
    sets = list(change.sets)
    if args.data_dir is not None:
        sets.append(f'data_dir="{args.data_dir}"')
    if args.socket is not None:
        sets.append(f'control.socket_path="{args.socket}"')
    try:
        recorded = read_settings_json(path)
    except (ValueError, OSError) as exc:
        raise CommandError(f"{path}: cannot read the recorded settings: {exc}") from None
    try:
        settings = replay_settings(recorded, type(change)(change.config, tuple(sets)))
    except ReplaySettingsError as exc:
        raise CommandError(str(exc)) from None
    from stemflex.daemon.replay.realtime_source import ControlPlayer
    from stemflex.daemon.service.loop import Service

    holder: dict[str, Service] = {}
    ended: set[str] = set()

    def on_end(name: str) -> None:
        ended.add(name)
        if ended >= {s.name for s in sources} and "service" in holder:
            holder["service"].stop("end of the recording")

    sources = replay_sources(path, rate=args.rate, on_end=on_end, held=not args.no_control)
    service = holder["service"] = Service(settings, sources=sources)
    player = None if args.no_control else ControlPlayer(path, settings.control.socket_path, sources[0].clock)
    print(
        f"playing {path.name} ({', '.join(s.name for s in sources)}) at {args.rate}x into the service; "
        f"data in {settings.data_dir}, control socket {settings.control.socket_path}",
        file=sys.stderr,
    )
    if player is not None:
        player.start()  # waits for the control socket, then starts the clock
    try:
        return service.run()
    finally:
        if player is not None:
            player.stop()
            if player.errors:
                print(f"control events not accepted: {'; '.join(player.errors[:5])}", file=sys.stderr)
