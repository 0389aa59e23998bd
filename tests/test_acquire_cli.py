"""`stemflex acquire` and `stemflex emulate` as real subprocesses, on real ptys, into a real MCAP file.

No test depends on how long a process takes: `acquire` runs until SIGTERM, sent once its partial file
holds what the test waits for (the writer flushes it as it goes), the bar is gated (held until the
tare is done), and the emulator is muted before the stop, so every line it sent is recorded.
Timeouts are bounds for a hung run (HUNG_S)."""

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
from stemflex.config.sources import CalibrationSettings, socem_settings
from stemflex.daemon.log.reader import McapScan
from stemflex.drivers.emulators import PlayerConfig, PlotRun, Trace
from stemflex.drivers.emulators.socem import SOCEM_GARBAGE, SocemEmulator
from stemflex.drivers.records import RawRecord
from stemflex.drivers.source import make_source

CLI = [sys.executable, "-m", "stemflex.daemon.cli"]
HUNG_S = 60.0


def _recorded(folder: Path, stem: str, topic: str) -> int:
    """Messages of ``topic`` in the partial file `acquire` is writing (what it has flushed so far)."""
    files = sorted(folder.glob(f"{stem}.partial*.mcap"))
    if not files:
        return 0
    return sum(1 for _ in McapScan(files[-1]).messages([topic]))


def _until(condition, what: str) -> None:
    deadline = time.monotonic() + HUNG_S
    while not condition():
        assert time.monotonic() < deadline, f"no {what} within {HUNG_S} s"
        time.sleep(0.05)


def _stop(proc: subprocess.Popen[str]) -> tuple[str, str]:
    proc.send_signal(signal.SIGTERM)
    return proc.communicate(timeout=HUNG_S)


def test_acquire_records_raw_first_then_samples_and_rejections(tmp_path: Path):
    cfg = PlayerConfig(rate_hz=300, speed_mm_s=300.0, pause_s=0.2, garbage_rate=0.03, seed=5, gated=True)
    emu = SocemEmulator([PlotRun(Trace.ramp(300.0, 10.0, 3), 0.2)], cfg)
    port = emu.start()
    out = tmp_path / "run1.mcap"
    tare = CalibrationSettings().tare_samples  # the default acquire runs with
    try:
        proc = subprocess.Popen([*CLI, "acquire", "--profile", "socem", "--port", port, "-o", str(out)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            # the bar held while the device sends the lines acquire tares on (the first ones after `s`)
            _until(lambda: emu.lines_sent > tare + 10, "tare lines")
            emu.player.release()
            emu.player.wait_travelled(0, HUNG_S)
            emu.muted = True  # nothing more: every line sent can reach the file before the stop
            lines = emu.lines_sent
            garbage = sum(n * (2 if kind == "overlong" else 1) for kind, n in emu.injected.items())
            raw = lines + garbage + 1  # data lines, garbage records and "Started!"
            _until(lambda: _recorded(tmp_path, "run1", "/raw/socem") >= raw, "raw records in the file")
        finally:
            stdout, stderr = _stop(proc)
    finally:
        emu.stop()
    assert proc.returncode == 0, stderr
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
    assert lines > tare + 300  # the standing lines and the plot's travel (1 s at 300 lines/s)
    # raw = data lines + garbage records + "Started!" (muted before the stop: nothing in flight)
    assert counts["/raw/socem"] == counts["/samples/force"] + counts["/rejection"] == raw
    assert counts["/samples/force"] == counts["/samples/position"] == lines
    for kind, n in emu.injected.items():
        factor = 2 if kind == "overlong" else 1
        assert reasons[SOCEM_GARBAGE[kind]] == n * factor, kind
    assert max(forces) > 9.0  # the plot's peaks (10 N, tared at start on a standing bar)
    assert "raw records" in stdout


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
            got, end = [], time.monotonic() + HUNG_S
            while len(got) <= 50 and time.monotonic() < end:
                r = src.recv(0.05)
                if r is not None:
                    got.append(r.data)
        assert got[0] == b"Started!" and len(got) > 50
        assert all(d.count(b"|") == 2 for d in got[1:])
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=HUNG_S)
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
        proc = subprocess.Popen([*CLI, "acquire", "--config", str(cfg), "-o", str(out)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:  # 1.5 s of the device's frames (two a sample at 200 Hz): the bar is well into the ramp
            _until(lambda: _recorded(tmp_path, "can", "/raw/cart") >= 600, "raw records in the file")
        finally:
            _, stderr = _stop(proc)
    finally:
        emu.stop()
    assert proc.returncode == 0, stderr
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
