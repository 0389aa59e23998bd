"""Sessions recorded by the live daemon for the replay benchmarks, cached in a work folder.

`stemflex run --profile can` as a real subprocess (tests/daemon_harness.py) reads an SLCAN adapter
emulated on a pty (python-can's ``slcan`` interface) at 2 kHz force + 2 kHz encoder frames; a plot
is started every 4 s through the control CLI (8 stems of the reference curve, 500 mm/s, 0.02 N
noise) and ended after its travel. The MCAP file the daemon wrote is kept as
``<work>/<name>.mcap``; a later run finds it there and records nothing (delete it to re-record).

``hour_from_live`` makes an hourly file out of a live recording: its recorded raw frames, control
events and gaps, repeated back to back with their host times shifted (plot ids get ``-hNN``);
every frame in it is one the live daemon received.
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_WORK = ROOT / "benchmarks" / ".work"
RATE_HZ, SPEED_MM_S, NOISE_N, PERIOD_S = 2000.0, 500.0, 0.02, 4.0


def _trace():
    from stemflex.drivers.emulators.trace import Trace
    from stemflex.solver.curve import force_curve

    return Trace.from_curve(force_curve(180.0, 160.0, 25.0, 8, 2.0e5))


def record_live(name: str, seconds: float, work: Path = DEFAULT_WORK, seed: int = 1) -> Path:
    """``<work>/<name>.mcap``: a ``seconds`` long CAN session recorded by the live daemon (cached)."""
    out = work / f"{name}.mcap"
    if not out.is_file():
        tmp = _record(name, seconds, work, seed, rotate_s=None)
        [mcap] = sorted(tmp.glob("*.mcap"))
        mcap.replace(out)
        shutil.rmtree(tmp)
    return out


def record_rotated(
    name: str, seconds: float, rotate_s: float, work: Path = DEFAULT_WORK, seed: int = 1
) -> Path:
    """``<work>/<name>/``: the files of one ``seconds`` long live session whose writer started a new
    file every ``rotate_s`` seconds (the daemon's hourly rotation, shortened) and the daemon's own
    plots.csv, as it wrote them (cached)."""
    out = work / name
    if not out.is_dir():
        _record(name, seconds, work, seed, rotate_s=rotate_s).replace(out)
    return out


def record_archive(
    files: int = 50, session_s: float = 30.0, rotate_s: float = 6.0, work: Path = DEFAULT_WORK,
    first_seed: int = 1,
) -> Path:
    """``<work>/archive-live-<session_s>s/``: live sessions of ``session_s`` seconds (seeds
    ``first_seed``, ``first_seed + 1``, ...), each in its own folder, cut by the writer's rotation
    every ``rotate_s`` seconds, until they hold at least ``files`` MCAP files: distinct recordings,
    as a season's archive holds them (cached)."""
    out = work / f"archive-live-{session_s:g}s"
    out.mkdir(parents=True, exist_ok=True)
    seed = first_seed
    while len(list(out.rglob("*.mcap"))) < files:
        folder = out / f"session{seed:02d}"
        if not folder.is_dir():
            record_rotated(f"s{seed:02d}", session_s, rotate_s, out, seed=seed).replace(folder)
        seed += 1
    return out


def _record(name: str, seconds: float, work: Path, seed: int, rotate_s: float | None) -> Path:
    """Run the live daemon for one session: a new folder in ``work`` with the MCAP files it wrote
    and its plots.csv."""
    sys.path.insert(0, str(ROOT / "tests"))
    from daemon_harness import Daemon
    from stemflex.drivers.emulators.player import PlayerConfig
    from stemflex.drivers.emulators.slcan import SlcanEmulator
    from stemflex.drivers.emulators.trace import PlotRun

    trace = _trace()
    travel_s = float(trace.x_mm[-1] - trace.x_mm[0]) / SPEED_MM_S
    plots = int(seconds // PERIOD_S)
    runs = [PlotRun(trace, pause_before_s=PERIOD_S - travel_s) for _ in range(plots)]
    config = PlayerConfig(rate_hz=RATE_HZ, speed_mm_s=SPEED_MM_S, noise_n=NOISE_N, seed=seed)
    emulator = SlcanEmulator(runs, config, keep_log=False)
    work.mkdir(parents=True, exist_ok=True)
    out = Path(tempfile.mkdtemp(dir=work, prefix=f"{name}.recorded."))
    with tempfile.TemporaryDirectory(dir=work) as tmp:
        folder = Path(tmp)
        settings = folder / "stemflex.toml"
        text = "[plots]\nlength_mm = 180.0\nheight_mm = 160.0\nspacing_mm = 25.0\nidle_end_s = 0\n"
        if rotate_s is not None:
            text += f"[recording]\nrotate_s = {rotate_s}\nfile_prefix = \"{name}\"\n"
        settings.write_text(text)
        port = emulator.start()
        try:
            with Daemon(folder, ["--config", str(settings), "--profile", "can", "--port", port]) as daemon:
                daemon.start()
                motion = emulator.frames.player.motion
                for k, start_s in enumerate(motion.start_s):
                    _sleep_until(emulator.t0 + start_s - 0.5)
                    _command(daemon, "plot", "start", f"{name}-P{k + 1:03d}", "--beams", "8")
                    _sleep_until(emulator.t0 + start_s + travel_s + 0.3)
                    _command(daemon, "plot", "end")
                _sleep_until(emulator.t0 + seconds)
                rc, _ = daemon.terminate()
                if rc != 0:
                    raise RuntimeError(f"daemon exited {rc}:\n{daemon.output()}")
        finally:
            emulator.stop()
        shutil.copytree(daemon.data_dir, out, dirs_exist_ok=True)
    return out


def _command(daemon, *args: str) -> None:
    """A plot command (``plot start ID ...`` or ``plot end``). On a loaded machine the daemon's loop
    can be too busy to answer within the CLI's 5 s (its first solve loads the solver's tables): the
    command is still queued there, so wait until the daemon's status shows it taken, and send it
    again only if it never is."""
    proc = daemon.cli(*args, check=False)
    if proc.returncode == 0:
        return
    if "no answer" not in proc.stderr:
        raise RuntimeError(f"{' '.join(args)}: {proc.stderr.strip()}")
    print(f"  {' '.join(args)}: {proc.stderr.strip()}; waiting for the daemon", file=sys.stderr)
    started = args[1] == "start"
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        status = daemon.cli("status", "--json", check=False)
        if status.returncode == 0:
            plot = (json.loads(status.stdout).get("pipeline") or {}).get("plot")
            open_id = plot.get("plot_id") if isinstance(plot, dict) else None
            if (open_id == args[2]) if started else (open_id is None):
                return
        time.sleep(0.5)
    daemon.cli(*args)


def _sleep_until(t_mono: float) -> None:
    delay = t_mono - time.monotonic()
    if delay > 0:
        time.sleep(delay)


def hour_from_live(source: Path, out_dir: Path, hours_s: float = 3600.0) -> Path:
    """One file of ``hours_s`` seconds: the live recording's inputs repeated, re-timed (cached).

    Written with the mcap package's Writer as the LogWriter writes them (same channels, metadata,
    chunk size and compression), the raw records' host times shifted with numpy, so that an hour
    is made in a minute or two."""
    out = out_dir / f"{source.stem}-hour.mcap"
    if out.is_file():
        return out
    import numpy as np
    from mcap.writer import CompressionType, Writer
    from stemflex.config.recording import RecordingSettings
    from stemflex.daemon.log import topics
    from stemflex.daemon.log.reader import McapScan

    scan = McapScan(source)
    inputs = list(scan.messages(["/raw/*", topics.CONTROL.name, topics.GAP.name]))
    first, last = inputs[0].log_time_ns, inputs[-1].log_time_ns
    span = last - first + 250_000  # one 4 kHz frame interval between the copies
    copies = max(1, round(hours_s * 1e9 / span))
    raw = [m for m in inputs if m.topic.startswith("/raw/")]
    sizes = {len(m.data) for m in raw}
    if len(sizes) != 1:
        raise ValueError("raw records of one size expected (CAN frames)")
    payload = np.frombuffer(b"".join(m.data for m in raw), np.uint8).reshape(len(raw), -1)
    is_raw = [m.topic.startswith("/raw/") for m in inputs]
    recording = RecordingSettings()
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".mcap.tmp")
    with open(tmp, "wb") as fh:
        w = Writer(fh, chunk_size=recording.chunk_bytes, compression=CompressionType.ZSTD)
        w.start(profile=topics.PROFILE, library="stemflex benchmark")
        for name, values in scan.metadata.items():
            if name == topics.METADATA_CLOCK:
                values = {**values, "file_name": out.name, "previous_file": ""}
            if name != topics.METADATA_CHANNELS:
                w.add_metadata(name, values)
        ids: dict[int, int] = {}
        for m in inputs:
            if m.channel.id not in ids:
                ch = m.channel
                schema = 0
                if ch.schema_encoding:
                    schema = w.register_schema(ch.schema_name, ch.schema_encoding, ch.schema)
                ids[ch.id] = w.register_channel(ch.topic, ch.message_encoding, schema, ch.metadata)
        channel = [ids[m.channel.id] for m in inputs]
        log_time = np.array([m.log_time_ns for m in inputs], np.int64)
        publish = np.array([m.publish_time_ns for m in inputs], np.int64)
        for k in range(copies):
            shift = k * span
            moved = payload.copy()
            times = moved[:, 1:17].view("<i8")  # host monotonic and wall ns (RawRecord header)
            times += shift
            blobs = iter([bytes(row) for row in moved])
            logs, pubs = (log_time + shift).tolist(), (publish + shift).tolist()
            for i, m in enumerate(inputs):
                if is_raw[i]:
                    data = next(blobs)
                else:
                    message = topics.decode_json(m.data)
                    for key in ("t_mono_ns", "t_wall_ns", "start_mono_ns", "end_mono_ns"):
                        if isinstance(message.get(key), int):
                            message[key] += shift
                    if message.get("plot_id"):
                        message["plot_id"] = f"{message['plot_id']}-h{k:02d}"
                    data = topics.encode_json(message)
                w.add_message(channel[i], logs[i], data, pubs[i])
        w.finish()
    tmp.replace(out)
    return out


if __name__ == "__main__":
    path = record_live("live60", 60.0)
    print(path, f"{path.stat().st_size / 1e6:.1f} MB")
    for archive in (record_archive(50, 30.0, 6.0), record_archive(40, 120.0, 12.0, first_seed=11)):
        mcaps = list(archive.rglob("*.mcap"))
        print(archive, f"{len(mcaps)} files, {sum(p.stat().st_size for p in mcaps) / 1e6:.0f} MB")
