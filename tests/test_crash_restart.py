"""kill -9 in the middle of a plot, then restart: the log is repaired, nothing before the last flush is
lost, finished plots are in plots.csv exactly once, and the plot plan goes on where it stood."""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

from daemon_harness import Daemon
from stemflex.daemon.log.reader import McapScan
from stemflex.daemon.log.recovery import is_complete
from stemflex.daemon.results.plots_csv import read_rows
from stemflex.drivers.emulators.player import PlayerConfig
from stemflex.drivers.emulators.socem import SocemEmulator
from stemflex.drivers.emulators.trace import PlotRun, Trace
from stemflex.drivers.records import RawRecord
from stemflex.solver.curve import force_curve

FLUSH_S = 0.5
SPEED, RATE = 200.0, 1000.0


def _wait_until(t_mono: float) -> None:
    delay = t_mono - time.monotonic()
    if delay > 0:
        time.sleep(delay)


def test_kill_9_mid_plot_then_restart(tmp_path: Path) -> None:
    trace = Trace.from_curve(force_curve(180.0, 160.0, 25.0, 6, 2.0e5))
    travel_s = trace.length_mm / SPEED
    # P1 measured, P2 killed half way, the daemon restarted in the long pause, P2 measured again
    plots = [PlotRun(trace, 3.0), PlotRun(trace, 1.5), PlotRun(trace, 5.0)]
    emulator = SocemEmulator(plots, PlayerConfig(rate_hz=RATE, speed_mm_s=SPEED, noise_n=0.02, seed=3))
    port = emulator.start()
    motion = emulator.player.motion
    config = tmp_path / "stemflex.toml"
    config.write_text(
        "[plots]\nlength_mm = 180.0\nheight_mm = 160.0\nspacing_mm = 25.0\nbeams = 6\nidle_end_s = 0\n"
        f"[recording]\nflush_interval_s = {FLUSH_S}\n"
    )
    plan = tmp_path / "plan.csv"
    plan.write_text("plot_id,rep,entry\nP1,1,Alpha\nP2,1,Beta\nP3,2,Gamma\n")
    args = ["--config", str(config), "--profile", "socem", "--port", port, "--plan", str(plan)]
    try:
        with Daemon(tmp_path, args) as first:
            ready_s = first.start()
            _wait_until(emulator.t0 + motion.start_s[0] - 0.6)
            assert "started plot P1" in first.cli("plot", "next").stdout
            _wait_until(emulator.t0 + motion.start_s[1] - 0.6)
            out = first.cli("plot", "next").stdout
            assert "ended plot P1" in out and "started plot P2" in out
            _wait_until(emulator.t0 + motion.start_s[1] + travel_s / 2)
            killed_ns = time.monotonic_ns()
            first.kill9()
        log_files = sorted(first.data_dir.glob("*.mcap"))
        assert len(log_files) == 1 and not is_complete(log_files[0])
        assert [r["plot_id"] for r in read_rows(first.data_dir / "plots.csv")] == ["P1"]

        with Daemon(tmp_path, args) as second:
            second.start()
            assert is_complete(log_files[0])  # repaired before READY
            assert second.notify is not None
            assert second.notify.seen("EXTEND_TIMEOUT_USEC")  # more start time asked for the repair
            status = second.cli("status").stdout
            assert f"recovered  {log_files[0].name}" in status
            _wait_until(emulator.t0 + motion.start_s[2] - 0.6)
            out = second.cli("plot", "next").stdout
            assert "started plot P2" in out  # P1 is done (in the CSV): the plan resumes at P2
            _wait_until(emulator.t0 + motion.start_s[2] + travel_s + 0.4)
            assert "ended plot P2" in second.cli("plot", "end").stdout
            rc, _ = second.terminate()
            assert rc == 0, second.output()
    finally:
        emulator.stop()

    # the repaired file: everything up to the last flush before the kill, the P2 start included
    scan = McapScan(log_files[0])
    raw_times, controls = [], []
    for msg in scan.messages():
        if msg.topic.startswith("/raw/"):
            raw_times.append(RawRecord.decode(msg.data).host_mono_ns)
        elif msg.topic == "/control":
            controls.append(msg.data)
    assert scan.report.damage == [] or all(
        "footer" in d.describe() or "torn" in d.describe() for d in scan.report.damage
    )
    lost_s = (killed_ns - max(raw_times)) / 1e9
    assert 0 <= lost_s <= FLUSH_S + 0.25  # flushed at least every FLUSH_S; 0.25 s for the flusher's wake-up
    assert any(b'"plot_id":"P2"' in c for c in controls)
    span_s = (max(raw_times) - min(raw_times)) / 1e9
    assert min(raw_times) / 1e9 < ready_s + 1.0  # from the daemon's start through P1 into P2 ...
    assert len(raw_times) >= 0.95 * RATE * span_s  # and no hole in between (the device sends RATE lines/s)

    rows = read_rows(tmp_path / "data" / "plots.csv")
    assert Counter(r["plot_id"] for r in rows) == {"P1": 1, "P2": 1}
    p2 = next(r for r in rows if r["plot_id"] == "P2")
    assert (p2["rep"], p2["entry"]) == ("1", "Beta")  # the plan's columns carried
    assert p2["flags"] == ""
    assert len(sorted((tmp_path / "data").glob("*.mcap"))) == 2
