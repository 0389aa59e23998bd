"""Benchmark of the live service through the real daemon (`stemflex run` subprocess, SOCEM emulator).

1. Latency: `plot end` sent on the control socket -> the plot's row in plots.csv (peaks, solver, CSV
   append + fsync, all inside the daemon), for plots of 8 stems from the solver's curve with noise.
   Baseline in the same run: the round trip of a `status` request (socket + loop, no plot work).
   Target: < 100 ms.
2. Memory: a long fast run (the emulator at --rate lines/s, the bar fast, plots started and ended
   back to back, MCAP files rotating every 20 s): the daemon's RSS sampled every second. A field
   day (8 h at 500 lines/s = 14.4 M records) cannot be replayed live in a benchmark; the run is
   scaled (--seconds at --rate) and the RSS slope is reported per million records. Target: flat.

Usage: .venv/bin/python benchmarks/bench_service.py [--plots N] [--seconds S] [--rate HZ]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from daemon_harness import Daemon
from stemflex.daemon.service.control_socket import request
from stemflex.drivers.emulators.player import PlayerConfig
from stemflex.drivers.emulators.socem import SocemEmulator
from stemflex.drivers.emulators.trace import PlotRun, Trace
from stemflex.solver.curve import force_curve

SETTINGS = "[plots]\nlength_mm = 180.0\nheight_mm = 160.0\nspacing_mm = 25.0\nbeams = 8\nidle_end_s = 0\n"


def _rss_bytes(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS")


def _csv_rows(path: Path) -> int:
    return max(path.read_bytes().count(b"\n") - 1, 0)


def _wait_until(t: float) -> None:
    if t > time.monotonic():
        time.sleep(t - time.monotonic())


def latency(workdir: Path, plots: int, solver: str = "") -> dict[str, Any]:
    speed, rate = 400.0, 1000.0
    trace = Trace.from_curve(force_curve(180.0, 160.0, 25.0, 8, 2.0e5))
    runs = [PlotRun(trace, 3.0 if i == 0 else 0.8) for i in range(plots)]
    emulator = SocemEmulator(runs, PlayerConfig(rate_hz=rate, speed_mm_s=speed, noise_n=0.02, seed=5))
    port = emulator.start()
    (workdir / "s.toml").write_text(SETTINGS + solver)
    ends, statuses, cpu = [], [], []
    try:
        with Daemon(
            workdir, ["--config", str(workdir / "s.toml"), "--profile", "socem", "--port", port]
        ) as d:
            d.start()
            csv = d.data_dir / "plots.csv"
            motion = emulator.player.motion
            for i in range(plots):
                _wait_until(emulator.t0 + motion.start_s[i] - 0.3)
                request(d.socket, "plot_start", plot_id=f"L{i}")
                _wait_until(emulator.t0 + motion.start_s[i] + trace.length_mm / speed + 0.2)
                t0 = time.perf_counter()
                request(d.socket, "status")
                statuses.append(time.perf_counter() - t0)
                before = _csv_rows(csv)
                t0 = time.perf_counter()
                request(d.socket, "plot_end")
                while _csv_rows(csv) == before:
                    time.sleep(0.0005)
                ends.append(time.perf_counter() - t0)
                cpu.append(request(d.socket, "status")["pipeline"]["last_processing_s"])
            d.terminate()
    finally:
        emulator.stop()
    return {
        "ends_ms": [round(1e3 * e, 1) for e in ends],
        "end_median_ms": 1e3 * statistics.median(ends),
        "end_max_ms": 1e3 * max(ends),
        "status_median_ms": 1e3 * statistics.median(statuses),
        "cpu_median_ms": 1e3 * statistics.median(cpu),
        "cpu_ms": [round(1e3 * c, 1) for c in cpu],
    }


def memory(workdir: Path, seconds: float, rate: float) -> dict[str, Any]:
    trace = Trace.from_curve(force_curve(180.0, 160.0, 25.0, 8, 2.0e5))
    config = PlayerConfig(rate_hz=rate, speed_mm_s=2000.0, pause_s=0.1, noise_n=0.02, loop=True, seed=9)
    emulator = SocemEmulator([PlotRun(trace, 0.1)], config)
    port = emulator.start()
    (workdir / "m.toml").write_text(SETTINGS + "[recording]\nrotate_s = 20.0\n")
    samples: list[tuple[float, int, int]] = []
    try:
        args = ["--config", str(workdir / "m.toml"), "--profile", "socem", "--port", port]
        with Daemon(workdir, args, watchdog_usec=2_000_000) as d:
            d.start()
            assert d.proc is not None
            t_start = time.monotonic()
            n = 0
            next_sample = t_start
            while time.monotonic() - t_start < seconds:
                request(d.socket, "plot_start", plot_id=f"M{n}")
                time.sleep(0.25)
                request(d.socket, "plot_end")
                n += 1
                if time.monotonic() >= next_sample:
                    status = request(d.socket, "status")
                    records = sum(s["records"] for s in status["sources"].values())
                    samples.append((time.monotonic() - t_start, records, _rss_bytes(d.proc.pid)))
                    next_sample += 1.0
            files = len(list(d.data_dir.glob("*.mcap")))
            d.terminate()
    finally:
        emulator.stop()
    t, rec, rss = (np.array(x, dtype=float) for x in zip(*samples, strict=True))
    third = max(len(rss) // 3, 1)
    slope = np.polyfit(rec[third:], rss[third:], 1)[0] if len(rss) > 3 else float("nan")
    picks = np.linspace(0, len(rss) - 1, min(len(rss), 9)).astype(int)
    return {
        "series": [(round(float(t[i])), round(float(rss[i]) / 2**20, 1)) for i in picks],
        "plots": float(n),
        "records": float(rec[-1]),
        "files": float(files),
        "rss_first_third_mib": float(np.mean(rss[:third]) / 2**20),
        "rss_last_third_mib": float(np.mean(rss[-third:]) / 2**20),
        "rss_max_mib": float(np.max(rss) / 2**20),
        "slope_mib_per_million_records": float(slope * 1e6 / 2**20),
        "records_per_s": float(rec[-1] / t[-1]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plots", type=int, default=8, help="plots in the latency run")
    parser.add_argument("--seconds", type=float, default=60.0, help="length of the memory run")
    parser.add_argument(
        "--rate", type=float, default=2000.0, help="emulator lines per second in the memory run"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "lat").mkdir()
        (Path(tmp) / "mem").mkdir()
        (Path(tmp) / "peaks").mkdir()
        lat = latency(Path(tmp) / "lat", args.plots)
        print(
            f"plot end -> row in plots.csv (the default: whole-trace fit in exact mode): median "
            f"{lat['end_median_ms']:.1f} ms, max {lat['end_max_ms']:.1f} ms (target < 100 ms) over "
            f"{args.plots} plots of 8 stems"
        )
        print(f"each plot, ms: {lat['ends_ms']}")
        print(f"the result's CPU time in the daemon, ms: median {lat['cpu_median_ms']:.1f}; {lat['cpu_ms']}")
        print(
            f"baseline status round trip: median {lat['status_median_ms']:.2f} ms; "
            f"ratio plot end / status {lat['end_median_ms'] / lat['status_median_ms']:.1f}"
        )
        peaks = latency(Path(tmp) / "peaks", args.plots, '[solver]\nestimator = "peaks"\n')
        print(
            f"baseline, same run, solver.estimator = peaks: median {peaks['end_median_ms']:.1f} ms "
            f"(CPU {peaks['cpu_median_ms']:.1f} ms); ratio default / peaks "
            f"{lat['end_median_ms'] / peaks['end_median_ms']:.2f} (CPU "
            f"{lat['cpu_median_ms'] / peaks['cpu_median_ms']:.2f})"
        )
        mem = memory(Path(tmp) / "mem", args.seconds, args.rate)
        print(
            f"memory run: {args.seconds:.0f} s, {mem['records']:.0f} records ({mem['records_per_s']:.0f}/s), "
            f"{mem['plots']:.0f} plots, {mem['files']:.0f} MCAP files"
        )
        print(
            f"daemon RSS: first third {mem['rss_first_third_mib']:.1f} MiB, last third "
            f"{mem['rss_last_third_mib']:.1f} MiB "
            f"(ratio {mem['rss_last_third_mib'] / mem['rss_first_third_mib']:.3f}), "
            f"max {mem['rss_max_mib']:.1f} MiB; slope after warm-up "
            f"{mem['slope_mib_per_million_records']:+.2f} MiB per million records"
        )
        print("RSS over the run (s, MiB):", mem["series"])


if __name__ == "__main__":
    main()
