"""The open plot solved ahead while the bar travels (`loads_prefetch`), through the live daemon.

The reference (`stemflex simulate`: 3 stems, l 600 mm, h 450 mm (0.75 l), s 20 mm, EI 12,000 N*mm^2, head
2.5 g, stem 1 g, bar friction 0.15; 12 segments, bar steps of 8 mm) draws the trace of a weak, short
wheat-like row; the SOCEM emulator plays it on a pty into `stemflex run`, the masses and friction
declared at the plot start. The session's first plot asks its nodes around the typical prior,
40,000 N*mm^2 (`loads_ahead`: the row's within x/÷ 1.7 of it), so none of the row nodes its end reads
(at 12,000) is among them. The bar stands at the row's end until the worker is idle; then the plot
is ended.

Shown, the same trace into two daemons, each with its own data folder (no kept ratio): with the solve
ahead (the default) every node the end reads was asked while the bar travelled, so the end asks the
worker for none (its count of computed runs does not move across the end) and the live row is the
loaded EI: within 2 % of the simulated EI (the issue's target; the trace's mesh and the loads'
correction are each 0.13 % off, tests/test_live_loads.py) and, to the bit, what a replay of its log
reads, with no flag (its spacing read from the slips, not from the maxima, which heads put before
the slips). With `solver.loads_solve_ahead = false` the end itself asks for the row's nodes (the count
moves after the end: the row is pending, or waited for them, as the machine's speed has it: not
asserted), and a replay of that log reads the same EI within the 2 %. Counts, not times: a busy
machine makes it slower, never different.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from daemon_harness import CLI, Daemon
from gated_drive import HUNG_S, daemon_status, travel, wait_held
from stemflex.daemon.cli import main as cli_main
from stemflex.daemon.pipeline.loads_ahead import ROW_SPAN, TYPICAL_EI_N_MM2
from stemflex.daemon.results.plots_csv import read_rows
from stemflex.drivers.emulators.player import PlayerConfig
from stemflex.drivers.emulators.socem import SocemEmulator
from stemflex.drivers.emulators.trace import PlotRun, Trace

EI = 12_000.0
ROW = ("--length", "600", "--height", "450", "--spacing", "20", "--beams", "3")
LOADS = ("--head-mass-g", "2.5", "--stem-mass-g", "1", "--bar-friction", "0.15")
RESOLUTION_MM = 0.254  # the SOCEM prints 0.01 in
TOLERANCE = 0.02
RUNS_S = 600.0  # a bound for the worker's hung runs (a row node is seconds of CPU), not a measure


def _simulate(out: Path, capsys: pytest.CaptureFixture[str], row: tuple[str, ...] = ROW) -> dict:
    args = ["simulate", *row, "--ei", str(EI), *LOADS, "--segments", "12", "--step", "8", "--json"]
    capsys.readouterr()
    assert cli_main([*args, "-o", str(out)]) == 0
    return dict(json.loads(capsys.readouterr().out))


def _loads(daemon: Daemon) -> dict:
    loads = daemon_status(daemon.socket)["pipeline"]["loads"]
    assert loads is not None and loads["runs_failed"] == 0, loads
    return dict(loads)


def _idle(daemon: Daemon, solves_after: int | None = None) -> dict:
    """Until the worker has nothing queued (and, with ``solves_after``, at least two solves ahead
    began since that count: one of them saw the whole travel) for a second; the loads' status then."""
    deadline = time.monotonic() + RUNS_S
    while True:
        first = _loads(daemon)
        seen = solves_after is None or first["solves_ahead"] >= solves_after + 2
        if first["runs_waiting"] == 0 and seen:
            time.sleep(1.0)
            again = _loads(daemon)
            if again["runs_waiting"] == 0 and again["runs_computed"] == first["runs_computed"]:
                return again
        assert time.monotonic() < deadline, f"the worker not idle within {RUNS_S} s\n{daemon.output()}"
        time.sleep(0.2)


@contextlib.contextmanager
def _travelled(workdir: Path, trace: Trace, ahead: bool, start: tuple[str, ...]) -> Iterator[Daemon]:
    """A daemon reading the SOCEM emulator's ``trace``: plot A1 started (``start``: its options) and
    the bar through the row, standing at its end; the daemon stopped (exit 0) after the block."""
    workdir.mkdir()
    config = workdir / "stemflex.toml"
    config.write_text(f"[plots]\nidle_end_s = 0\n[solver]\nloads_solve_ahead = {str(ahead).lower()}\n")
    player = PlayerConfig(rate_hz=1000.0, speed_mm_s=200.0, noise_n=0.0005, seed=3, gated=True)
    emulator = SocemEmulator([PlotRun(trace, 0.5)], player)
    port = emulator.start()
    try:
        with Daemon(workdir, ["--config", str(config), "--profile", "socem", "--port", port]) as daemon:
            daemon.start()
            wait_held(daemon.socket, emulator, 0, RESOLUTION_MM)
            daemon.cli("plot", "start", "A1", *start)
            travel(daemon.socket, emulator, 0, RESOLUTION_MM)
            yield daemon
            rc, _ = daemon.terminate(timeout_s=HUNG_S)
            assert rc == 0, daemon.output()
    finally:
        emulator.stop()


def _session(workdir: Path, trace: Trace, ahead: bool) -> tuple[dict[str, str], dict, dict, Path]:
    """One plot of ``trace`` into a daemon; (its row, loads' status before and after its end, data)."""
    with _travelled(workdir, trace, ahead, (*ROW, *LOADS)) as daemon:
        before = _idle(daemon, solves_after=_loads(daemon)["solves_ahead"] if ahead else None)
        daemon.cli("plot", "end")
        (row,) = read_rows(daemon.data_dir / "plots.csv")
        after = _idle(daemon)
    return row, before, after, daemon.data_dir


def _replay(data: Path, out: Path) -> dict[str, str]:
    logs = map(str, sorted(data.glob("*.mcap")))
    cmd = [*CLI, "replay", *logs, "-o", str(out), "--jobs", "1", "--no-progress"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=RUNS_S)
    assert proc.returncode == 0, proc.stderr
    (row,) = read_rows(out)
    return row


def test_the_live_plot_end_reads_what_its_solve_ahead_asked_for(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert EI < TYPICAL_EI_N_MM2 / ROW_SPAN  # the start's row nodes are not the end's
    sim = tmp_path / "sim.csv"
    _simulate(sim, capsys)
    trace = Trace.from_csv(sim)

    row, before, after, data = _session(tmp_path / "ahead", trace, ahead=True)
    assert before["solves_ahead"] > 0
    assert after["runs_computed"] == before["runs_computed"], (before, after)  # the end asked for none
    assert row["flags"] == "", row  # a row the reference drew as declared: nothing doubtful
    # the slips are s apart (the row end's first cycles slip 2 % short of it; a head's maximum comes
    # 100 mm before its slip here, which the estimate once took for the stem's place: spacing_mismatch)
    assert abs(float(row["spacing_estimated_mm"]) / 20.0 - 1.0) < 0.05, row
    assert abs(float(row["ei_n_mm2"]) / EI - 1.0) <= TOLERANCE, row
    replayed = _replay(data, tmp_path / "ahead.csv")
    assert (row["ei_n_mm2"], row["flags"]) == (replayed["ei_n_mm2"], replayed["flags"]), (row, replayed)

    base, base_before, base_after, base_data = _session(tmp_path / "baseline", trace, ahead=False)
    assert base_before["solves_ahead"] == base_after["solves_ahead"] == 0
    assert base_after["runs_computed"] > base_before["runs_computed"], (base_before, base_after)
    base_replayed = _replay(base_data, tmp_path / "baseline.csv")
    assert abs(float(base_replayed["ei_n_mm2"]) / EI - 1.0) <= TOLERANCE, base_replayed
    print(f"solve ahead: {before['solves_ahead']} solves, {before['runs_computed']} runs before the end, "
          f"none after; EI {float(row['ei_n_mm2']) / EI - 1:+.2%} ({row['flags']}). Without: "
          f"{base_after['runs_computed'] - base_before['runs_computed']} runs after the end, live row "
          f"{base['ei_n_mm2'] or 'pending'} ({base['flags']}), "
          f"replay {float(base_replayed['ei_n_mm2']) / EI - 1:+.2%}")


def test_a_new_geometry_past_the_bound_reads_the_fit_across_geometries_live(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A 5-stem row of the same stems (s 12 mm), the solve ahead off, ended as soon as the bar stands:
    its end needs the row's nodes, whose runs (each seconds of CPU, several of them: beyond the plot
    end's 2 s bound) it cannot wait for, so the correction across geometries (`loads_surrogate`,
    fitted to rows of 5-8 stems) stands in. The live row has its EI, flagged loads_approximate,
    within 0.6 % of what the replay of its log reads from the nodes' own runs (the daemon's worker
    made them after the end; the fit's held-out maximum at these loads is 0.55 %), and both are
    within 2 % of the simulated EI."""
    row = ("--length", "600", "--height", "450", "--spacing", "12", "--beams", "5")
    sim = tmp_path / "sim5.csv"
    _simulate(sim, capsys, row)
    with _travelled(tmp_path / "new", Trace.from_csv(sim), False, (*row, *LOADS)) as daemon:
        daemon.cli("plot", "end")
        (live,) = read_rows(daemon.data_dir / "plots.csv")
        deadline = time.monotonic() + RUNS_S
        while "loads' correction of plot A1 computed" not in daemon.output():  # its nodes' own runs
            assert time.monotonic() < deadline, f"not computed within {RUNS_S} s\n{daemon.output()}"
            time.sleep(0.5)
    flags = set(live["flags"].split(";"))
    assert "loads_pending" not in flags and live["ei_n_mm2"], live
    assert "loads_approximate" in flags, live  # the row's nodes were not kept by the end
    replayed = _replay(daemon.data_dir, daemon.data_dir / "replayed.csv")  # the worker's ratios beside
    assert "loads_approximate" not in replayed["flags"] and replayed["ei_n_mm2"], replayed
    assert abs(float(replayed["ei_n_mm2"]) / EI - 1.0) <= TOLERANCE, replayed
    assert abs(float(live["ei_n_mm2"]) / float(replayed["ei_n_mm2"]) - 1.0) < 0.006, (live, replayed)
    print(f"live {float(live['ei_n_mm2']) / EI - 1:+.2%} ({live['flags']}), replay "
          f"{float(replayed['ei_n_mm2']) / EI - 1:+.2%}: the stand-in "
          f"{float(live['ei_n_mm2']) / float(replayed['ei_n_mm2']) - 1:+.3%} off the nodes' own runs")
