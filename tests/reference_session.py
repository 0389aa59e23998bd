"""Plays reference-model traces through the live path: the SOCEM emulator on a pty, `stemflex run` as a
subprocess, each plot started (with its geometry and t) and ended on the control socket (the
requests `stemflex plot start/end` send; a CLI subprocess per plot is too slow on a loaded machine).

Used by tests/test_e2e_reference.py and benchmarks/bench_trace_reader.py. The bar travels at
200 mm/s and the emulator prints 1000 lines/s, so the daemon sees a sample every 0.2 mm of travel
(positions printed in 0.01 in, forces in 1 mN), with Gaussian noise on the force.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from daemon_harness import Daemon
from reference_traces import ReferenceTrace
from stemflex.daemon.results.plots_csv import read_rows
from stemflex.daemon.service.control_socket import request
from stemflex.drivers.emulators.player import PlayerConfig
from stemflex.drivers.emulators.socem import SocemEmulator
from stemflex.drivers.emulators.trace import Motion, PlotRun

SPEED_MM_S = 200.0
RATE_HZ = 1000.0
LEAD_S = 0.3  # a plot's travel starts this long after the daemon opened it
PAUSE_S = 0.5  # the shortest pause between two plots


@dataclass(frozen=True)
class Session:
    rows: dict[str, dict[str, str]]  # plot_id -> plots.csv row written live
    mcap: Path  # the log the daemon wrote
    csv: Path


def _wait_until(t_mono: float) -> None:
    delay = t_mono - time.monotonic()
    if delay > 0:
        time.sleep(delay)


def play(
    workdir: Path,
    plots: list[ReferenceTrace],
    settings_toml: str,
    *,
    noise_n: float,
    seed: int,
    speed_mm_s: float = SPEED_MM_S,
    rate_hz: float = RATE_HZ,
) -> Session:
    """One daemon run over every plot in turn (plot id = the reference trace's name)."""
    runs = [PlotRun(p.trace(), 3600.0) for p in plots]  # each bar travel is scheduled as its plot opens
    config = PlayerConfig(rate_hz=rate_hz, speed_mm_s=speed_mm_s, noise_n=noise_n, seed=seed)
    emulator = SocemEmulator(runs, config)
    port = emulator.start()
    toml = workdir / "stemflex.toml"
    toml.write_text(settings_toml)
    try:
        with Daemon(workdir, ["--config", str(toml), "--profile", "socem", "--port", port]) as daemon:
            daemon.start()
            motion = emulator.player.motion
            for i, p in enumerate(plots):
                geometry = {"length_mm": p.length_mm, "height_mm": p.height_mm, "spacing_mm": p.spacing_mm}
                request(daemon.socket, "plot_start", plot_id=p.name, overrides={**geometry, "beams": p.stems})
                # the bar stood still since the last plot (or since the start): now that the plot
                # is open, its travel begins LEAD_S from now, however long the machine took to get
                # here; the samples already played (a bar standing still) are the same either way
                ended = float(motion.start_s[i - 1]) + runs[i - 1].trace.length_mm / speed_mm_s if i else 0.0
                runs[i] = PlotRun(p.trace(), max(time.monotonic() - emulator.t0 + LEAD_S - ended, PAUSE_S))
                emulator.player.motion = motion = Motion(runs, speed_mm_s)
                _wait_until(
                    emulator.t0 + float(motion.start_s[i]) + runs[i].trace.length_mm / speed_mm_s + 0.3
                )
                request(daemon.socket, "plot_end")
            rc, _ = daemon.terminate()
            assert rc == 0, daemon.output()
    finally:
        emulator.stop()
    csv_path = daemon.data_dir / "plots.csv"
    (mcap,) = sorted(daemon.data_dir.glob("*.mcap"))
    return Session({r["plot_id"]: r for r in read_rows(csv_path)}, mcap, csv_path)
