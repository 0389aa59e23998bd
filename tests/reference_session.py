"""Plays reference-model traces through the live path: the SOCEM emulator on a pty, `stemflex run` as a
subprocess, each plot started (with its geometry and t) and ended on the control socket (the
requests `stemflex plot start/end` send; a CLI subprocess per plot is too slow on a loaded machine).

Used by tests/test_e2e_reference.py, tests/test_friction_calibration.py and
benchmarks/bench_trace_reader.py. The bar travels at 200 mm/s and the emulator prints 1000 lines/s,
so the daemon sees a sample every 0.2 mm of travel (positions printed in 0.01 in, forces in 1 mN),
with Gaussian noise on the force.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from daemon_harness import Daemon
from gated_drive import HUNG_S, travel, wait_held
from reference_traces import ReferenceTrace
from replay_support import TracePlot
from stemflex.daemon.results.plots_csv import read_rows
from stemflex.daemon.service.control_socket import request
from stemflex.drivers.emulators.player import PlayerConfig
from stemflex.drivers.emulators.socem import SocemEmulator
from stemflex.drivers.emulators.trace import PlotRun

SPEED_MM_S = 200.0
RATE_HZ = 1000.0
PAUSE_S = 0.5  # the bar stands still before each plot, then is held there until the plot is open
RESOLUTION_MM = 0.254  # the SOCEM prints 0.01 in


@dataclass(frozen=True)
class Session:
    rows: dict[str, dict[str, str]]  # plot_id -> plots.csv row written live
    mcap: Path  # the log the daemon wrote
    csv: Path


def started(trace: ReferenceTrace) -> TracePlot:
    """A reference trace as a plot: its name for the id, started with its geometry and t."""
    overrides = {"length_mm": trace.length_mm, "height_mm": trace.height_mm,
                 "spacing_mm": trace.spacing_mm, "beams": trace.stems}  # fmt: skip
    return TracePlot(trace.name, trace.trace(), overrides)


def play(
    workdir: Path,
    plots: list[TracePlot],
    settings_toml: str,
    *,
    noise_n: float,
    seed: int,
    speed_mm_s: float = SPEED_MM_S,
    rate_hz: float = RATE_HZ,
) -> Session:
    """One daemon run over every plot in turn, each started with its overrides (geometry, t, masses,
    friction: what `stemflex plot start` gives). The bar is gated: each plot is opened while the bar
    is held at its start, the bar released, the plot ended once the daemon has seen the bar stand at
    its end (however long the machine takes)."""
    runs = [PlotRun(p.trace, PAUSE_S) for p in plots]
    config = PlayerConfig(rate_hz=rate_hz, speed_mm_s=speed_mm_s, noise_n=noise_n, seed=seed, gated=True)
    emulator = SocemEmulator(runs, config)
    port = emulator.start()
    toml = workdir / "stemflex.toml"
    toml.write_text(settings_toml)
    try:
        with Daemon(workdir, ["--config", str(toml), "--profile", "socem", "--port", port]) as daemon:
            daemon.start()
            for i, p in enumerate(plots):
                wait_held(daemon.socket, emulator, i, RESOLUTION_MM)
                request(daemon.socket, "plot_start", plot_id=p.plot_id, overrides=dict(p.overrides),
                        timeout_s=HUNG_S)  # fmt: skip
                travel(daemon.socket, emulator, i, RESOLUTION_MM)
                request(daemon.socket, "plot_end", timeout_s=HUNG_S)
            rc, _ = daemon.terminate()
            assert rc == 0, daemon.output()
    finally:
        emulator.stop()
    csv_path = daemon.data_dir / "plots.csv"
    (mcap,) = sorted(daemon.data_dir.glob("*.mcap"))
    return Session({r["plot_id"]: r for r in read_rows(csv_path)}, mcap, csv_path)
