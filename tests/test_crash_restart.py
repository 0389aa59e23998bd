"""kill -9 in the middle of a plot, then restart: the log is repaired, nothing before the last flush is
lost, finished plots are in plots.csv exactly once, and the plot plan goes on where it stood.

How soon a flush follows the data is a latency: benchmarks/bench_flush_latency.py measures it. Here
the test kills the daemon after the file has grown twice since the daemon saw the bar half way
through P2, and the repaired file must hold everything up to there, without a hole."""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

import numpy as np
from daemon_harness import Daemon
from gated_drive import HUNG_S, plot_start_mm, travel, wait_daemon_sees, wait_held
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
RESOLUTION_MM = 0.254  # the SOCEM prints 0.01 in


def _wait_grown(path: Path, times: int) -> None:
    """Until the file has been seen to grow ``times`` times (each growth: a flush, or a chunk closed)."""
    deadline = time.monotonic() + HUNG_S
    size, grown = path.stat().st_size, 0
    while grown < times:
        assert time.monotonic() < deadline, f"{path} grew {grown} of {times} times within {HUNG_S} s"
        time.sleep(0.01)
        now = path.stat().st_size
        grown, size = grown + (now > size), now


def test_kill_9_mid_plot_then_restart(tmp_path: Path) -> None:
    trace = Trace.from_curve(force_curve(180.0, 160.0, 25.0, 6, 2.0e5))
    # P1 measured, P2 killed half way, the daemon restarted while the bar is held before the third
    # run, where P2 is measured again (the bar is gated: it stands at each plot's start until released)
    plots = [PlotRun(trace, 0.5), PlotRun(trace, 0.5), PlotRun(trace, 0.5)]
    player_config = PlayerConfig(rate_hz=RATE, speed_mm_s=SPEED, noise_n=0.02, seed=3, gated=True)
    emulator = SocemEmulator(plots, player_config)
    port = emulator.start()
    config = tmp_path / "stemflex.toml"
    config.write_text(
        "[plots]\nlength_mm = 180.0\nheight_mm = 160.0\nspacing_mm = 25.0\nbeams = 6\nidle_end_s = 0\n"
        f"[recording]\nflush_interval_s = {FLUSH_S}\n"
        '[solver]\nmodel = "prbm"\n'  # the closed form drew the trace: the closed form solves it
    )
    plan = tmp_path / "plan.csv"
    plan.write_text("plot_id,rep,entry\nP1,1,Alpha\nP2,1,Beta\nP3,2,Gamma\n")
    args = ["--config", str(config), "--profile", "socem", "--port", port, "--plan", str(plan)]
    p2_start_mm = plot_start_mm(emulator, 1)
    p2_half_mm = p2_start_mm + trace.length_mm / 2
    try:
        with Daemon(tmp_path, args) as first:
            first.start()
            wait_held(first.socket, emulator, 0, RESOLUTION_MM)  # raw data flows before P1 starts
            assert "started plot P1" in first.cli("plot", "next").stdout
            travel(first.socket, emulator, 0, RESOLUTION_MM)
            out = first.cli("plot", "next").stdout
            assert "ended plot P1" in out and "started plot P2" in out
            emulator.player.release()
            # the daemon has seen the bar half way through P2; then two flushes at least
            wait_daemon_sees(first.socket, p2_half_mm, RESOLUTION_MM / 2, beyond=True)
            (log_file,) = sorted(first.data_dir.glob("*.mcap"))
            _wait_grown(log_file, 2)
            first.kill9()
        log_files = sorted(first.data_dir.glob("*.mcap"))
        assert log_files == [log_file] and not is_complete(log_file)
        assert [r["plot_id"] for r in read_rows(first.data_dir / "plots.csv")] == ["P1"]

        with Daemon(tmp_path, args) as second:
            second.start()
            assert is_complete(log_file)  # repaired before READY
            assert second.notify is not None
            assert second.notify.seen("EXTEND_TIMEOUT_USEC")  # more start time asked for the repair
            status = second.cli("status").stdout
            assert f"recovered  {log_file.name}" in status
            emulator.player.wait_travelled(1, HUNG_S)  # the bar finished the killed run, now held
            wait_held(second.socket, emulator, 2, RESOLUTION_MM)
            out = second.cli("plot", "next").stdout
            assert "started plot P2" in out  # P1 is done (in the CSV): the plan resumes at P2
            travel(second.socket, emulator, 2, RESOLUTION_MM)
            assert "ended plot P2" in second.cli("plot", "end").stdout
            rc, _ = second.terminate()
            assert rc == 0, second.output()
    finally:
        emulator.stop()

    # the repaired file: the P2 start and raw data of P2's travel, and no hole in the raw stream
    scan = McapScan(log_file)
    raw: list[tuple[int, float, int]] = []  # (host ns, position mm, device ms) of each data line
    controls = []
    for msg in scan.messages():
        if msg.topic.startswith("/raw/"):
            record = RawRecord.decode(msg.data)
            fields = record.data.decode(errors="replace").strip().split("|")
            if len(fields) == 3:
                raw.append((record.host_mono_ns, float(fields[0]) * 25.4, int(fields[2])))
        elif msg.topic == "/control":
            controls.append(json.loads(msg.data))
    assert scan.report.damage == [] or all(
        "footer" in d.describe() or "torn" in d.describe() for d in scan.report.damage
    )
    starts = {c["plot_id"]: c["t_mono_ns"] for c in controls if c["kind"] == "plot_start"}
    assert set(starts) == {"P1", "P2"}
    assert raw[0][0] < starts["P1"]  # raw data from before P1's start ...
    assert max(x for _, x, _ in raw) >= p2_half_mm - RESOLUTION_MM  # ... into P2's travel, half way
    assert max(t for t, _, _ in raw) > starts["P2"]
    # no hole, judged by the device's clock (ms since its start; a line a sample at RATE = 1000 Hz,
    # the printed ms truncated, so two consecutive lines differ by 0..2 ms and none is missing
    # where the lines number at least the ms they span)
    ms = np.array([m for _, _, m in raw])
    assert np.all(np.diff(ms) >= 0) and int(np.max(np.diff(ms))) <= 2
    assert len(ms) >= ms[-1] - ms[0]

    rows = read_rows(tmp_path / "data" / "plots.csv")
    assert Counter(r["plot_id"] for r in rows) == {"P1": 1, "P2": 1}
    p2 = next(r for r in rows if r["plot_id"] == "P2")
    assert (p2["rep"], p2["entry"]) == ("1", "Beta")  # the plan's columns carried
    assert p2["flags"] == ""
    assert len(sorted((tmp_path / "data").glob("*.mcap"))) == 2
