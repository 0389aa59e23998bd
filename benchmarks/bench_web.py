"""Benchmark of the operator's page under load, through the real daemon (`stemflex run --web`).

The SOCEM emulator sends 2000 lines/s (2 kHz force + 2 kHz bar travel, one of each per line),
playing the large-deflection reference's 8-stem row (tests/data/) over and over; the benchmark
starts a plot in every pause through the control socket and the daemon ends it when the bar
stands still. Three phases, one daemon each, the same load:

1. ``off``: web page disabled (the acquisition alone: the baseline);
2. ``idle``: web page enabled, no screen connected;
3. ``screens``: three SSE clients (httpx, in this process) plus one real browser (headless
   Chromium, the page itself) for --minutes.

Reported: records lost (lines sent by the emulator against records the daemon received and
logged, and the readers' drop counters), the daemon's RSS over the screens phase (first third
against last third), the daemon's CPU per phase (% of one core) and the web thread's own CPU, the
screen updates per second, and the sample-to-screen latency: for the SSE clients the arrival time
of each trace update minus the host time of the newest sample in it (read from the device); for
the browser the time the page drew it minus the same. The machine is shared: absolute CPU figures
move with the other work on it, the ratio to the baseline phase less so.

Usage: .venv/bin/python benchmarks/bench_web.py [--minutes 10] [--baseline-minutes 2] [--clients 3]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
from stemflex.daemon.service.control_socket import ControlError, request
from stemflex.drivers.emulators.player import PlayerConfig
from stemflex.drivers.emulators.socem import SocemEmulator
from stemflex.drivers.emulators.trace import PlotRun, Trace

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from daemon_harness import Daemon  # noqa: E402  (the tests' harness: stemflex run as a subprocess)

RATE_HZ, SPEED_MM_S, PAUSE_S = 2000.0, 200.0, 1.5
REFERENCE = ROOT / "tests" / "data" / "reference_row_l180_h160_s25_t8_ei2e5.csv"
SETTINGS = "[plots]\nlength_mm = 180.0\nheight_mm = 160.0\nspacing_mm = 25.0\nbeams = 8\nidle_end_s = 0.5\n"


def _proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))] if s else float("nan")


class SseClient(threading.Thread):
    def __init__(self, url: str, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.url, self.stop = url, stop
        self.latencies_ms: list[float] = []
        self.updates = 0
        self.errors = 0

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                with httpx.stream("GET", self.url, timeout=30) as resp:
                    name = ""
                    for line in resp.iter_lines():
                        if self.stop.is_set():
                            return
                        if line.startswith("event: "):
                            name = line[7:]
                        elif line.startswith("data: ") and name == "trace":
                            arrived = time.time_ns()
                            data = json.loads(line[6:])
                            self.updates += 1
                            self.latencies_ms.append((arrived - data["sample_wall_ns"]) / 1e6)
            except httpx.HTTPError:
                self.errors += 1
                time.sleep(0.5)


def _browser(url: str) -> Any:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    os.environ.setdefault("SE_OFFLINE", "true")
    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        options.add_argument(arg)
    options.add_argument("--window-size=1400,1000")
    driver = webdriver.Chrome(options=options, service=Service(shutil.which("chromedriver") or ""))
    driver.get(url)
    return driver


def phase(name: str, seconds: float, web: bool, clients: int, browser: bool) -> dict[str, Any]:
    work = Path(tempfile.mkdtemp(prefix=f"bench-web-{name}-"))
    trace = Trace.from_csv(REFERENCE)
    cycle_s = PAUSE_S + trace.length_mm / SPEED_MM_S
    runs = [PlotRun(trace, 4.0 if i == 0 else PAUSE_S) for i in range(int((seconds + 30) / cycle_s) + 2)]
    emulator = SocemEmulator(runs, PlayerConfig(rate_hz=RATE_HZ, speed_mm_s=SPEED_MM_S, noise_n=0.02, seed=3))
    port = emulator.start()
    (work / "s.toml").write_text(SETTINGS)
    args = ["--config", str(work / "s.toml"), "--profile", "socem", "--port", port]
    if web:
        args += ["--web", "127.0.0.1:0"]
    out: dict[str, Any] = {"phase": name}
    stop = threading.Event()
    sse: list[SseClient] = []
    driver = None
    with Daemon(work, args) as daemon:
        daemon.start()
        pid = daemon.proc.pid
        status = request(daemon.socket, "status")
        url = status["screens"][0]["url"] if web else None
        if url and browser:
            driver = _browser(url)
        for _ in range(clients if url else 0):
            sse.append(SseClient(url + "api/live", stop))
            sse[-1].start()
        motion = emulator.player.motion
        # let the first plot pass unmeasured while everything connects; measure from the next pause
        i = next(
            k for k, s in enumerate(motion.start_s) if emulator.t0 + s - PAUSE_S > time.monotonic() + 0.5
        )
        t0 = time.monotonic()
        cpu0 = _proc_cpu_s(pid)
        web_cpu0 = (status["screens"][0].get("cpu_s") or 0.0) if web else 0.0
        ticks0 = status["screens"][0]["ticks"] if web else 0
        lat_skip = [len(c.latencies_ms) for c in sse]
        rss: list[tuple[float, float]] = []
        plots = 0
        next_rss = t0
        while time.monotonic() - t0 < seconds:
            start = emulator.t0 + motion.start_s[i]
            while time.monotonic() < start - 0.4:
                if time.monotonic() >= next_rss:
                    rss.append((time.monotonic() - t0, _rss_mib(pid)))
                    next_rss += 10.0
                time.sleep(0.05)
            try:
                request(daemon.socket, "plot_start", plot_id=f"B{i:04d}")
                plots += 1
            except ControlError as exc:
                print(f"plot {i}: {exc}", file=sys.stderr)
            i += 1
        elapsed = time.monotonic() - t0
        cpu = _proc_cpu_s(pid) - cpu0
        status = request(daemon.socket, "status")
        lines_sent = emulator.lines_sent
        records = sum(s["records"] for s in status["sources"].values())
        out.update(
            seconds=round(elapsed, 1),
            plots_started=plots,
            plots_written=status["plots_written"],
            cpu_pct_of_core=round(100 * cpu / elapsed, 2),
            lines_sent=lines_sent,
            records=records,
            rss_mib=rss,
        )
        if web:
            screen_status = httpx.get(url + "api/status", timeout=10).json()
            out["reader_dropped"] = sum(src["dropped"] for src in screen_status["sources"])
            out["source_losses"] = sum(src["losses"] for src in screen_status["sources"])
            screen = status["screens"][0]
            out["web_thread_cpu_pct"] = round(100 * ((screen.get("cpu_s") or 0.0) - web_cpu0) / elapsed, 2)
            out["hub_items_dropped"] = screen["items_dropped"]
            out["broadcast_ticks_per_s"] = round((screen["ticks"] - ticks0) / elapsed, 1)
            out["messages_dropped"] = screen["messages_dropped"]
        if sse:
            lat = [v for c, k in zip(sse, lat_skip, strict=True) for v in c.latencies_ms[k:]]
            out["sse_updates_per_s"] = round(sum(c.updates for c in sse) / len(sse) / elapsed, 1)
            out["sse_latency_ms"] = {
                "median": round(statistics.median(lat), 1),
                "p95": round(_pct(lat, 0.95), 1),
                "max": round(max(lat), 1),
                "n": len(lat),
            }
            out["sse_errors"] = sum(c.errors for c in sse)
        if driver is not None:
            stats = driver.execute_script("return window.stemflexStats")
            lat = stats["latencies_ms"]
            out["browser"] = {
                "updates": stats["updates"],
                "draws": stats["draws"],
                "latency_ms": {
                    "median": round(statistics.median(lat), 1),
                    "p95": round(_pct(lat, 0.95), 1),
                    "max": round(max(lat), 1),
                    "n": len(lat),
                },
            }
            driver.quit()
        stop.set()
        rc, _ = daemon.terminate()
        out["lines_sent_at_stop"] = emulator.lines_sent
        out["exit"] = rc
    emulator.stop()
    out["raw_records_logged"] = _raw_logged(daemon.data_dir)
    return out


def _raw_logged(data_dir: Path) -> int:
    from mcap.reader import make_reader

    total = 0
    for path in sorted(data_dir.glob("*.mcap")):
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        if summary is None or summary.statistics is None:
            continue
        raw = {cid for cid, ch in summary.channels.items() if ch.topic.startswith("/raw/")}
        total += sum(n for cid, n in summary.statistics.channel_message_counts.items() if cid in raw)
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the phase with screens")
    ap.add_argument("--baseline-minutes", type=float, default=2.0, help="length of each baseline phase")
    ap.add_argument("--clients", type=int, default=3, help="SSE clients besides the browser")
    ap.add_argument("--no-browser", action="store_true")
    args = ap.parse_args()
    results = [
        phase("off", args.baseline_minutes * 60, web=False, clients=0, browser=False),
        phase("idle", args.baseline_minutes * 60, web=True, clients=0, browser=False),
        phase("screens", args.minutes * 60, web=True, clients=args.clients, browser=not args.no_browser),
    ]
    for r in results:
        rss = r.pop("rss_mib")
        third = max(1, len(rss) // 3)
        first = statistics.mean(v for _, v in rss[:third]) if rss else float("nan")
        last = statistics.mean(v for _, v in rss[-third:]) if rss else float("nan")
        r["rss_first_third_mib"], r["rss_last_third_mib"] = round(first, 1), round(last, 1)
        r["rss_ratio_last_first"] = round(last / first, 3) if rss else None
        r["rss_max_mib"] = round(max((v for _, v in rss), default=float("nan")), 1)
        r["records_not_received_at_end"] = r["lines_sent"] - r["records"]
        r["sent_minus_logged"] = r["lines_sent_at_stop"] - r["raw_records_logged"]
        print(json.dumps(r))
    off, idle, screens = results
    print(
        f"\ndaemon CPU, % of one core: off {off['cpu_pct_of_core']}, idle {idle['cpu_pct_of_core']}, "
        f"screens {screens['cpu_pct_of_core']}; web part (screens - off): "
        f"{screens['cpu_pct_of_core'] - off['cpu_pct_of_core']:.2f} % of a core "
        f"(ratio {screens['cpu_pct_of_core'] / off['cpu_pct_of_core']:.3f}); web thread alone "
        f"{screens.get('web_thread_cpu_pct')} % (target < 5 %)"
    )
    print(
        f"records: sent {screens['lines_sent_at_stop']} by the stop, logged raw "
        f"{screens['raw_records_logged']}"
        f" (difference {screens['lines_sent_at_stop'] - screens['raw_records_logged']}); dropped by the "
        f"reader {screens.get('reader_dropped')}, source losses {screens.get('source_losses')}; screen "
        f"items dropped {screens.get('hub_items_dropped')}"
    )
    print(
        f"latency sample -> screen: SSE {screens.get('sse_latency_ms')}, browser "
        f"{(screens.get('browser') or {}).get('latency_ms')} (target < 250 ms)"
    )
    print(
        f"RSS with screens: first third {screens['rss_first_third_mib']} MiB, last third "
        f"{screens['rss_last_third_mib']} MiB (ratio {screens['rss_ratio_last_first']})"
    )


if __name__ == "__main__":
    main()
