"""The control CLI as subprocesses against a real daemon: output, errors, and no network listener."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

from daemon_harness import CLI, Daemon
from stemflex.drivers.emulators.player import PlayerConfig
from stemflex.drivers.emulators.socem import SocemEmulator
from stemflex.drivers.emulators.trace import PlotRun, Trace


def _inet_sockets(pid: int) -> list[str]:
    """Listening or connected IPv4/IPv6 sockets of a process (from /proc: what `ss -p` reads)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[len("socket:[") : -1])
    found = []
    for table in ("tcp", "tcp6", "udp", "udp6"):
        path = Path(f"/proc/net/{table}")
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            cols = line.split()
            if cols[9] in inodes:
                found.append(f"{table} {cols[1]}")
    return found


def test_cli_against_running_daemon(tmp_path: Path) -> None:
    emulator = SocemEmulator(
        [PlotRun(Trace.ramp(300.0, 10.0, 6), 1.0)], PlayerConfig(rate_hz=500, speed_mm_s=300)
    )
    port = emulator.start()
    try:
        with Daemon(tmp_path, ["--profile", "socem", "--port", port], watchdog_usec=None) as daemon:
            daemon.start()
            assert daemon.proc is not None
            assert _inet_sockets(daemon.proc.pid) == []  # no network listener unless the settings ask

            end = daemon.cli("plot", "end", check=False)
            assert end.returncode == 2
            assert end.stderr.strip() == "stemflex plot: error: no plot is open"
            bad = daemon.cli("plot", "start", "A1", "--length", "-3", check=False)
            assert bad.returncode == 2 and "--length must be positive" in bad.stderr

            assert daemon.cli("plot", "start", "A1", "--beams", "6").stdout == "started plot A1\n"
            assert daemon.cli("tare").stdout == "tared\n"
            text = daemon.cli("status").stdout
            assert text.startswith("state      running (healthy)")
            assert "socem:" in text and "records/s" in text
            assert "plot       A1:" in text
            assert "disk free" in text
            data = json.loads(daemon.cli("status", "--json").stdout)
            assert data["pipeline"]["plot"]["plot_id"] == "A1"
            assert data["disk_free_bytes"] > 0
            assert data["recording"]["healthy"] is True
            assert daemon.cli("plot", "end").stdout == "ended plot A1\n"
            rc, _ = daemon.terminate()
            assert rc == 0
    finally:
        emulator.stop()


def test_cli_without_daemon_says_so(tmp_path: Path) -> None:
    proc = subprocess.run(
        [*CLI, "status", "--socket", str(tmp_path / "none.sock")], capture_output=True, text=True, timeout=30
    )
    assert proc.returncode == 2
    assert "is `stemflex run` running?" in proc.stderr


def test_run_with_bad_settings_names_key_and_file(tmp_path: Path) -> None:
    config = tmp_path / "stemflex.toml"
    config.write_text("[recording]\nflush_intervl_s = 0.5\n")
    proc = subprocess.run(
        [*CLI, "run", "--config", str(config), "--data-dir", str(tmp_path / "d")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2
    assert f"{config}: unknown key 'recording.flush_intervl_s'" in proc.stderr
    assert not (tmp_path / "d").exists()  # nothing started
