"""`stemflex acquire` and `stemflex emulate` as real subprocesses, on real ptys, into a real MCAP file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from stemflex.config.sources import socem_settings
from stemflex.drivers.emulators import PlayerConfig, PlotRun, Trace
from stemflex.drivers.emulators.socem import SOCEM_GARBAGE, SocemEmulator
from stemflex.drivers.records import RawRecord
from stemflex.drivers.source import make_source

CLI = [sys.executable, "-m", "stemflex.daemon.cli"]


def test_acquire_records_raw_first_then_samples_and_rejections(tmp_path: Path):
    cfg = PlayerConfig(rate_hz=300, speed_mm_s=300.0, pause_s=0.2, garbage_rate=0.03, seed=5)
    # the bar starts when the emulator does: stand still long enough for acquire to start and tare
    emu = SocemEmulator([PlotRun(Trace.ramp(300.0, 10.0, 3), 2.5)], cfg)
    port = emu.start()
    out = tmp_path / "run1.mcap"
    try:
        proc = subprocess.run([*CLI, "acquire", "--profile", "socem", "--port", port, "--seconds", "3.5",
                               "-o", str(out)], capture_output=True, text=True, timeout=30)
    finally:
        emu.stop()
    assert proc.returncode == 0, proc.stderr
    assert out.exists() and not list(tmp_path.glob("*.partial*"))
    counts: Counter[str] = Counter()
    reasons: Counter[str] = Counter()
    forces = []
    with open(out, "rb") as fh:
        reader = make_reader(fh)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        for _schema, channel, message in reader.iter_messages():
            counts[channel.topic] += 1
            if channel.topic == "/raw/socem":
                RawRecord.decode(message.data)  # every raw message is a whole record
            elif channel.topic == "/rejection":
                reasons[json.loads(message.data)["reason"]] += 1
            elif channel.topic == "/samples/force":
                forces.append(json.loads(message.data)["force_n"])
    assert json.loads(meta["settings"]["json"])["sources"][0]["profile"] == "socem"
    assert "tare_n" in json.loads(meta["calibration"]["json"])["sources"]["socem"]
    lines = emu.lines_sent
    assert lines > 250
    # raw = data lines + garbage records + "Started!" (and "Stopped!" if it made it before close)
    assert counts["/raw/socem"] == counts["/samples/force"] + counts["/rejection"]
    assert counts["/samples/force"] == counts["/samples/position"]
    assert lines - 10 <= counts["/samples/force"] <= lines  # the last lines may be in flight at close
    for kind, n in emu.injected.items():
        factor = 2 if kind == "overlong" else 1
        # exact, but for garbage in flight when the port was closed
        assert n * factor - factor <= reasons[SOCEM_GARBAGE[kind]] <= n * factor, kind
    assert max(forces) > 9.0  # the plot's peaks (10 N, tared at start on a standing bar)
    assert "raw records" in proc.stdout


def test_acquire_rejects_bad_arguments(tmp_path: Path):
    bad = subprocess.run([*CLI, "acquire", "--seconds", "1", "-o", str(tmp_path / "x.mcap")],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "--profile" in bad.stderr
    unknown = subprocess.run([*CLI, "acquire", "--profile", "nope", "--port", "/dev/null", "-o",
                              str(tmp_path / "x.mcap")], capture_output=True, text=True, timeout=30)
    assert unknown.returncode == 2 and "unknown profile" in unknown.stderr


def test_emulate_socem_prints_its_port_and_stops_on_sigterm(tmp_path: Path):
    link = tmp_path / "ttyEMU"
    cmd = [*CLI, "emulate", "socem", "--rate", "200", "--noise", "0.1", "--link", str(link)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path == str(link) and os.path.islink(path)
        with make_source(socem_settings(path)) as src:
            got, end = [], time.monotonic() + 0.5
            while time.monotonic() < end:
                r = src.recv(0.05)
                if r is not None:
                    got.append(r.data)
        assert got[0] == b"Started!" and len(got) > 50
        assert all(d.count(b"|") == 2 for d in got[1:])
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "records sent" in err
    assert not link.exists()


def test_acquire_with_a_config_file_and_an_slcan_adapter(tmp_path: Path):
    from stemflex.drivers.emulators.slcan import SlcanEmulator

    emu = SlcanEmulator([Trace.ramp()], PlayerConfig(rate_hz=200, garbage_rate=0.02, seed=2))
    port = emu.start()
    cfg = tmp_path / "cart.toml"
    frames = "\n".join(
        f"""[[sources.frames]]
arbitration_id = {cid}
dlc = 8
[sources.frames.signals.{name}]
role = "{role}"
unit = "{unit}"
start_byte = 0
length = {length}
signed = {signed}
[sources.frames.signals.time]
role = "device_time"
unit = "us"
start_byte = 4
length = 4
wrap = true
"""
        for cid, name, role, unit, length, signed in [(0x101, "force", "force", "mN", 4, "true"),
                                                        (0x102, "enc", "position", "counts", 2, "false")]
    )
    head = f'[[sources]]\nkind = "can"\nname = "cart"\ninterface = "slcan"\nchannel = "{port}"\n'
    options = "bus_options = { sleep_after_open = 0.0 }\n"
    cfg.write_text(f"{head}{options}{frames}\n[calibration]\ncounts_per_mm = 20.0\n")
    out = tmp_path / "can.mcap"
    try:
        proc = subprocess.run([*CLI, "acquire", "--config", str(cfg), "--seconds", "1.5", "-o", str(out)],
                              capture_output=True, text=True, timeout=30)
    finally:
        emu.stop()
    assert proc.returncode == 0, proc.stderr
    counts: Counter[str] = Counter()
    positions = []
    with open(out, "rb") as fh:
        for _schema, channel, message in make_reader(fh).iter_messages():
            counts[channel.topic] += 1
            if channel.topic == "/samples/position":
                positions.append(json.loads(message.data)["position_mm"])
    decoded = counts["/samples/force"] + counts["/samples/position"] + counts["/rejection"]
    assert counts["/raw/cart"] == decoded and counts["/samples/force"] > 150 and counts["/rejection"] >= 1
    # the config's 20 counts/mm, not the emulator's 40: every position comes out doubled (to a count)
    sent = emu.log.arrays()["position_mm"][: len(positions)]
    assert max(positions) > 10.0
    assert np.all(np.abs(np.array(positions) - 2.0 * sent) <= 0.05 + 1e-9)
