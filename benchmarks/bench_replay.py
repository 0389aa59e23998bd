"""Replay throughput on sessions the live daemon recorded, whole processes, beside python-can's
BLFReader on the same frames (same run).

Sessions (benchmarks/live_sessions.py, cached in benchmarks/.work): ``stemflex run --profile can``
against the SLCAN emulator on a pty at 2 kHz force + 2 kHz encoder frames, a plot started every
4 s, 60 s (and 20 s for the archive). The BLF file holds the live recording's raw CAN frames
(``can.BLFWriter``). In one run, best of three interleaved repetitions each:

1. 8 copies of the 60 s session in one ``stemflex replay --jobs 1`` process (start-up included)
   against BLFReader reading as many frames: in its own process (``import can`` included) and as a
   bare read in this process (no start-up): records/s and ratios, by wall clock and by CPU time
   (user + system of the process; the machine is shared, so wall clock is disturbed by other work);
2. ``--hour``: one hour made of the live minute (its recorded frames repeated, re-timed, written by
   the LogWriter: every frame in it is one the live daemon received), replayed by one process;
3. ``--archive``: live sessions of 30 s (seeds 1, 2, ...) recorded with the writer's rotation
   shortened to 6 s, until they hold at least 50 files, and sessions of 120 s (seeds 11, 12, ...)
   rotated every 12 s until they hold 40 more (distinct recordings, each chained across its
   files), replayed on 1 and 2 local processes and on a 2-worker Dask LocalCluster (worker
   processes), with the scaling efficiency T1 / (2 T2); the CSVs of the three runs are checked
   equal byte for byte, and their rows equal to those the live daemon wrote to its plots.csv.

Run: ``.venv/bin/python benchmarks/bench_replay.py [--hour] [--archive]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import can
from live_sessions import DEFAULT_WORK, hour_from_live, record_archive, record_live

CLI = [sys.executable, "-m", "stemflex.daemon.cli"]


def blf_of(mcap: Path) -> tuple[Path, int]:
    """The recording's raw CAN frames as a BLF file (cached beside it); returns (path, frames)."""
    from stemflex.daemon.log.reader import McapScan
    from stemflex.drivers.records import RawRecord

    out = mcap.with_suffix(".blf")
    frames = 0
    if not out.is_file():
        tmp = out.with_suffix(".blf.tmp")
        writer = can.BLFWriter(str(tmp))
        for m in McapScan(mcap).messages(["/raw/*"]):
            r = RawRecord.decode(m.data)
            msg = can.Message(timestamp=r.host_wall_ns / 1e9, arbitration_id=r.can_id, data=r.data, dlc=r.dlc)
            writer.on_message_received(msg)
        writer.stop()
        tmp.replace(out)
    frames = sum(1 for _ in can.BLFReader(str(out)))
    return out, frames


def timed(cmd: list[str]) -> tuple[float, float, str]:
    """(wall s, CPU s of the child, its stderr) of one whole process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.stderr


def copies(src: Path, folder: Path, n: int) -> Path:
    """``n`` copies of ``src`` in ``folder`` (hard links where possible)."""
    if folder.is_dir() and len(list(folder.glob("*.mcap"))) == n:
        return folder
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    for k in range(n):
        dst = folder / f"{src.stem}-{k:03d}.mcap"
        try:
            os.link(src, dst)
        except OSError:
            shutil.copyfile(src, dst)
    return folder


def bench_eight(work: Path) -> None:
    live = record_live("live60", 60.0, work)
    blf, frames = blf_of(live)
    eight = copies(live, work / "eight", 8)
    total = 8 * frames
    code = f"import can\nfor _ in range(8):\n    sum(1 for _ in can.BLFReader({str(blf)!r}))"
    blf_cmd = [sys.executable, "-c", code]
    replay_cmd = [*CLI, "replay", str(eight), "--jobs", "1", "-o", str(work / "eight.csv"), "--no-progress"]
    one_cmd = [*CLI, "replay", str(next(eight.glob("*.mcap"))), "--jobs", "1", "-o", str(work / "one.csv"),
               "--no-progress"]  # fmt: skip
    runs: dict[str, list[tuple[float, float]]] = {"replay": [], "blf_process": [], "blf_bare": [], "one": []}
    for _ in range(3):
        wall, cpu, _err = timed(replay_cmd)
        runs["replay"].append((wall, cpu))
        runs["one"].append(timed(one_cmd)[:2])
        wall, cpu, _err = timed(blf_cmd)
        runs["blf_process"].append((wall, cpu))
        t0, c0 = time.perf_counter(), time.process_time()
        n = sum(sum(1 for _ in can.BLFReader(str(blf))) for _ in range(8))
        runs["blf_bare"].append((time.perf_counter() - t0, time.process_time() - c0))
        assert n == total
    best = {k: (min(w for w, _ in v), min(c for _, c in v)) for k, v in runs.items()}
    mb = live.stat().st_size / 1e6
    print(f"live session: {live.name}, {frames} raw CAN frames, {mb:.1f} MB; x 8 = {total}")
    for key, label in (
        ("replay", "stemflex replay, 8 files, one process (start-up incl.)"),
        ("blf_process", "BLFReader, same frames, own process (import incl.)"),
        ("blf_bare", "BLFReader, same frames, bare read in this process"),
    ):
        wall, cpu = best[key]
        print(f"  {label:<56} {total / wall:>11,.0f} records/s wall, {total / cpu:>11,.0f} /s CPU")
    rw, rc = best["replay"]
    for key in ("blf_process", "blf_bare"):
        bw, bc = best[key]
        print(f"  replay / {key:<12}: {bw / rw:5.2f}x by wall clock, {bc / rc:5.2f}x by CPU time")
    ow, oc = best["one"]
    per_file = (rc - oc) / 7
    print(f"  by CPU time: {per_file:.2f} s a file once started ({frames / per_file:,.0f} records/s), "
          f"start-up {oc - per_file:.2f} s once per process (one file: {oc:.2f} s CPU, {ow:.2f} s wall)")


def bench_hour(work: Path) -> None:
    live = record_live("live60", 60.0, work)
    t0 = time.perf_counter()
    hour = hour_from_live(live, work / "hour")
    made = time.perf_counter() - t0
    cmd = [*CLI, "replay", str(hour), "--jobs", "1", "-o", str(work / "hour.csv"), "--no-progress"]
    wall, cpu, err = timed(cmd)
    last = err.strip().splitlines()[-1]
    mark = "ok" if wall < 30 else "OVER 30 s"
    quiet = "ok" if cpu < 30 else "OVER 30 s"
    print(f"one hour from the live minute: {hour.stat().st_size / 1e6:.0f} MB (made in {made:.0f} s): "
          f"replayed in {wall:.1f} s wall [{mark}], {cpu:.1f} s CPU [{quiet}], whole process, one core\n"
          f"  (on a quiet machine the process has its core to itself: its wall time is about its CPU time)\n"
          f"  {last}")


def bench_archive(work: Path, files: int) -> None:
    import distributed
    from stemflex.daemon.results.plots_csv import read_rows

    folders = [record_archive(files, 30.0, 6.0, work), record_archive(40, 120.0, 12.0, work, first_seed=11)]
    mcaps = sorted(p for folder in folders for p in folder.rglob("*.mcap"))
    sessions = [p.parent for folder in folders for p in sorted(folder.glob("*/plots.csv"))]
    size = sum(p.stat().st_size for p in mcaps) / 1e6
    records = 0
    outs = {}
    times = {}
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, scheduler_port=0
    ) as cluster:
        address = cluster.scheduler_address
        for label, extra in (("1 process", ["--jobs", "1"]), ("2 processes", ["--jobs", "2"]),
                             ("Dask, 2 workers", ["--cluster", address])):  # fmt: skip
            out = work / f"archive-{label.split()[0]}.csv"
            summary = work / "archive-summary.json"
            cmd = [*CLI, "replay", *map(str, folders), *extra, "-o", str(out), "--no-progress", "--no-resume",
                   "--summary-json", str(summary)]  # fmt: skip
            times[label] = timed(cmd)[:2]
            outs[label] = out.read_bytes()
            records = json.loads(summary.read_text())["raw_records"]
    assert len(set(outs.values())) == 1, "the three runs wrote different CSVs"
    live_rows = [row for folder in sessions for row in read_rows(folder / "plots.csv")]
    assert read_rows(work / "archive-1.csv") == live_rows, "replay rows differ from the live plots.csv"
    print(f"archive: {len(mcaps)} live-recorded files ({size:.0f} MB, {records} raw records) of "
          f"{len(sessions)} sessions (each one recording chained over its files); whole processes:")
    t1 = times["1 process"][0]
    for label, (wall, cpu) in times.items():
        eff = "" if label == "1 process" else f", scaling efficiency {t1 / (2 * wall) * 100:.0f} %"
        whose = "the client's only" if label.startswith("Dask") else "with its workers"
        print(f"  {label:<16} {wall:6.1f} s wall ({records / wall:,.0f} records/s), {cpu:5.1f} s CPU "
              f"({whose}){eff}")
    print(f"  (the three CSVs are identical byte for byte; their {len(live_rows)} rows are those of the "
          "live daemon's plots.csv files)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=DEFAULT_WORK, help="recordings cache (benchmarks/.work)")
    parser.add_argument("--hour", action="store_true", help="also replay one hour made of the live minute")
    parser.add_argument(
        "--archive", type=int, nargs="?", const=50, default=0, metavar="N",
        help="also an archive of at least N live-recorded files (default 50)",
    )
    parser.add_argument("--skip-eight", action="store_true", help="leave out the 8-file comparison")
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start")
    if not args.skip_eight:
        bench_eight(args.work)
    if args.hour:
        bench_hour(args.work)
    if args.archive:
        bench_archive(args.work, args.archive)
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
