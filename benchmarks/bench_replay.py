"""Replay and MCAP-writer throughput, beside python-can's BLFReader on the same frames (same run).

A synthetic CAN session (the "can" profile: load-cell frames 0x101 and encoder frames 0x102, each
at 2 kHz, plots of 8 stems every few seconds) is recorded with the LogWriter, and the same frames
are written to a BLF file with ``can.BLFWriter``. Then, in one run:

- BLFReader: bare read of every frame (the baseline);
- MCAP decode: the recorded inputs decoded in batches (``input_batches``, what replay reads), and
  one message at a time (``read_inputs``), no pipeline;
- replay: decode + the live Pipeline + the plots.csv (``replay_recording`` + ``write_rows_csv``);
- (each: the best of three interleaved runs)
- a SOCEM serial session of the same length and plots at 2 kHz lines, replayed (text parsing; no
  BLF counterpart);
- writer: ``write_raw`` for both sources plus ``write_json`` for the decoded samples (what the live
  service writes at 2+2 kHz), as records/s and the CPU share that 2+2 kHz costs.

The one-hour figures are extrapolated linearly from the measured rate (replay cost is per record:
the pipeline keeps one plot in memory at a time); ``--hour`` also records a real one-hour session
(about 3 minutes to make, 0.4 GB in the temporary folder) and replays it.
Run: ``.venv/bin/python benchmarks/bench_replay.py
[--seconds 60]``.
"""

from __future__ import annotations

import argparse
import struct
import tempfile
import time
from pathlib import Path
from typing import Any

import can
from stemflex.config.recording import RecordingSettings
from stemflex.config.settings import Settings
from stemflex.config.sources import (
    CAN_ENCODER_ID,
    CAN_FORCE_ID,
    can_settings,
    profile_calibration,
    socem_settings,
)
from stemflex.daemon.log import topics as topics
from stemflex.daemon.log.batches import input_batches
from stemflex.daemon.log.control_events import ControlEvent
from stemflex.daemon.log.reader import McapScan, read_inputs
from stemflex.daemon.log.writer import LogWriter, software_metadata
from stemflex.daemon.pipeline.output_topics import SAMPLES_FORCE, SAMPLES_POSITION
from stemflex.daemon.replay.reprocess import replay_recording, write_rows_csv
from stemflex.drivers.records import RawRecord, RecordKind

RATE_HZ = 2000  # per signal
SPEED_MM_S = 150.0
SPACING_MM = 24.9
STEMS = 8
WALL0 = 1_780_000_000_000_000_000


def _force_n(x_mm: float) -> float:
    """Triangular stem peaks of 3 N, one per spacing (the pipeline's job is the same as real data)."""
    if x_mm < 0 or x_mm > STEMS * SPACING_MM:
        return 0.0
    phase = (x_mm / SPACING_MM) % 1.0
    return 3.0 * min(phase / 0.8, (1.0 - phase) / 0.2)


def _writer(folder: Path, source: Any, calibration: Any) -> LogWriter:
    """A LogWriter recording one source with these settings, as the daemon records them."""
    tree: dict[str, Any] = {
        "sources": [source.model_dump()],
        "recording": RecordingSettings(rotate_bytes=2**40, rotate_s=1e9).model_dump(),
    }
    if calibration is not None:
        tree["calibration"] = calibration.model_dump()
    settings = Settings.model_validate(tree)
    metadata = {
        topics.METADATA_SETTINGS: {"json": settings.to_json()},
        topics.METADATA_SOFTWARE: software_metadata(),
    }
    return LogWriter(settings.recording, folder, metadata, flusher=False)


class _Plots:
    """Plots of 8 stems with a 1 s pause between them; records their start and end events."""

    def __init__(self, writer: LogWriter, prefix: str) -> None:
        self.writer, self.prefix = writer, prefix
        self.plot_s = STEMS * SPACING_MM / SPEED_MM_S + 1.0
        self.period_s = self.plot_s + 1.0
        self.count = 0
        self.x0: float | None = None  # bar travel (mm) at the open plot's start

    def at(self, t_s: float, t_ns: int) -> float | None:
        """The open plot's start travel at time t_s (None between plots)."""
        in_plot = (t_s - 1.0) % self.period_s < self.plot_s
        if in_plot and self.x0 is None:
            self.count += 1
            event = ControlEvent.plot_start(f"{self.prefix}{self.count}", t_ns, WALL0 + t_ns)
            self.writer.write_json(topics.CONTROL, event.to_dict(), t_ns)
            self.x0 = SPEED_MM_S * (t_s - 1.0)
        elif not in_plot and self.x0 is not None:
            self.writer.write_json(topics.CONTROL, ControlEvent.plot_end(t_ns, WALL0 + t_ns).to_dict(), t_ns)
            self.x0 = None
        return self.x0


def make_session(folder: Path, seconds: float, blf_too: bool = True) -> tuple[Path, Path, int]:
    """The MCAP recording and the BLF file of the same frames; returns (mcap, blf, frames)."""
    writer = _writer(folder, can_settings("bench", name="can"), profile_calibration("can"))
    blf_path = folder / "session.blf"
    blf = can.BLFWriter(str(blf_path)) if blf_too else None
    plots = _Plots(writer, "P")
    n = int(seconds * RATE_HZ)
    frames = 0
    for i in range(n):
        t_s = 1.0 + i / RATE_HZ
        t_ns = round(t_s * 1e9)
        plot_x0 = plots.at(t_s, t_ns)
        x_mm = SPEED_MM_S * (t_s - 1.0)
        force_mn = round(_force_n(x_mm - plot_x0) * 1000) if plot_x0 is not None else 0
        device_us = i * 1_000_000 // RATE_HZ
        counts = round(x_mm * 40.0) % 65536
        for can_id, data in (
            (CAN_FORCE_ID, struct.pack("<iI", force_mn, device_us)),
            (CAN_ENCODER_ID, struct.pack("<HHI", counts, 0, device_us)),
        ):
            record = RawRecord(RecordKind.CAN_FRAME, t_ns, WALL0 + t_ns, data, can_id, 8)
            writer.write_raw("can", record)
            stamp = (WALL0 + t_ns) / 1e9
            if blf is not None:
                blf.on_message_received(can.Message(timestamp=stamp, arbitration_id=can_id, data=data))
            frames += 1
    writer.close()
    if blf is not None:
        blf.stop()
    return writer.files[0], blf_path, frames


def make_serial_session(folder: Path, seconds: float, rate_hz: int = 2000) -> tuple[Path, int]:
    """A SOCEM session (``inches|force N|ms`` lines at ``rate_hz``, the same plots); returns (mcap, lines)."""
    writer = _writer(folder, socem_settings("/dev/null"), None)
    plots = _Plots(writer, "S")
    n = int(seconds * rate_hz)
    for i in range(n):
        t_s = 1.0 + i / rate_hz
        t_ns = round(t_s * 1e9)
        plot_x0 = plots.at(t_s, t_ns)
        x_mm = SPEED_MM_S * (t_s - 1.0)
        force = _force_n(x_mm - plot_x0) if plot_x0 is not None else 0.0
        line = f"{x_mm / 25.4:.2f}|{force:.3f}|{i * 1000 // rate_hz}".encode()
        writer.write_raw("socem", RawRecord(RecordKind.SERIAL_LINE, t_ns, WALL0 + t_ns, line))
    writer.close()
    return writer.files[0], n


def bench_serial(folder: Path, seconds: float) -> None:
    """Replay of a SOCEM session: text lines, parsed in batches (no BLF counterpart: CAN only)."""
    path, lines = make_serial_session(folder, seconds)
    runs = [bench_replay(path, folder) for _ in range(3)]
    records, plots, took = min(runs, key=lambda r: r[2])
    assert records == lines
    rate = records / took
    print(f"SOCEM serial session, {seconds:g} s at 2 kHz ({lines} lines, {plots} plots): replay "
          f"{rate:,.0f} records/s; one hour at 2 kHz ~{3600 * 2000 / rate:.1f} s (extrapolated)")


def bench_hour(folder: Path) -> None:
    """Real one-hour recordings reprocessed end to end: CAN at 2+2 kHz (14.4 M frames, and the
    process's peak memory), then SOCEM lines at 2 kHz (7.2 M lines)."""
    import resource

    t0 = time.perf_counter()
    path, _, frames = make_session(folder, 3600.0, blf_too=False)
    made = time.perf_counter() - t0
    records, plots, took = bench_replay(path, folder)
    assert records == frames
    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"one hour at 2+2 kHz, measured: {frames} frames, MCAP {path.stat().st_size / 1e6:.0f} MB "
          f"(made in {made:.0f} s): replayed in {took:.1f} s = {frames / took:,.0f} records/s, "
          f"{plots} plots; peak RSS of the benchmark process {rss_mib:.0f} MiB")
    path.unlink()
    t0 = time.perf_counter()
    path, lines = make_serial_session(folder, 3600.0)
    made = time.perf_counter() - t0
    records, plots, took = bench_replay(path, folder)
    assert records == lines
    print(f"one hour of SOCEM lines at 2 kHz, measured: {lines} lines, MCAP "
          f"{path.stat().st_size / 1e6:.0f} MB (made in {made:.0f} s): replayed in {took:.1f} s = "
          f"{lines / took:,.0f} records/s, {plots} plots")


def bench_blf(path: Path) -> tuple[int, float]:
    t0 = time.perf_counter()
    n = sum(1 for _ in can.BLFReader(str(path)))
    return n, time.perf_counter() - t0


def bench_decode(path: Path) -> tuple[int, float]:
    t0 = time.perf_counter()
    n = sum(1 for kind, *_ in read_inputs(path) if kind == "raw")
    return n, time.perf_counter() - t0


def bench_batches(path: Path) -> tuple[int, float]:
    t0 = time.perf_counter()
    n = sum(len(batch) for kind, _t, _s, batch in input_batches(McapScan(path)) if kind == "raw")
    return n, time.perf_counter() - t0


def bench_replay(path: Path, folder: Path) -> tuple[int, int, float]:
    import stemflex.daemon.pipeline.core  # noqa: F401  (scipy and the solver load once, not per record)

    t0 = time.perf_counter()
    result = replay_recording([path])
    write_rows_csv(result.rows, folder / "replayed.csv")
    return result.records, len(result.rows), time.perf_counter() - t0


def bench_writer(folder: Path, records: int) -> tuple[float, float]:
    """Write 2 raw records + 2 samples per 1/2000 s; returns (raw records/s, CPU s per second of 2+2 kHz)."""
    w = LogWriter(RecordingSettings(), folder, {"settings": {"json": "{}"}})
    data = struct.pack("<iI", 1234, 0)
    cpu0, t0 = time.process_time(), time.perf_counter()
    for i in range(records // 2):
        t_ns = i * 500_000
        w.write_raw("can", RawRecord(RecordKind.CAN_FRAME, t_ns, WALL0 + t_ns, data, CAN_FORCE_ID, 8))
        w.write_raw("can", RawRecord(RecordKind.CAN_FRAME, t_ns, WALL0 + t_ns, data, CAN_ENCODER_ID, 8))
        t_s = t_ns / 1e9
        force = {"source": "can", "t_s": t_s, "device_t_s": t_s, "force_n": 1.234}
        position = {"source": "can", "t_s": t_s, "device_t_s": t_s, "position_mm": 5.5}
        w.write_json(SAMPLES_FORCE, force, t_ns)
        w.write_json(SAMPLES_POSITION, position, t_ns)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    w.close()
    seconds_of_data = records / 2 / RATE_HZ
    return records / wall, cpu / seconds_of_data


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="length of the synthetic session (s)")
    parser.add_argument("--hour", action="store_true", help="also record and replay a real one-hour session")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        t0 = time.perf_counter()
        mcap_path, blf_path, frames = make_session(folder, args.seconds)
        mb_mcap, mb_blf = mcap_path.stat().st_size / 1e6, blf_path.stat().st_size / 1e6
        print(
            f"session: {args.seconds:g} s at 2+2 kHz = {frames} CAN frames; MCAP {mb_mcap:.1f} MB, "
            f"BLF {mb_blf:.1f} MB (made in {time.perf_counter() - t0:.1f} s)"
        )
        # best of 3 runs each, interleaved, so a busy machine penalizes all of them alike
        blf_runs, bat_runs, dec_runs, rep_runs = [], [], [], []
        for _ in range(3):
            blf_runs.append(bench_blf(blf_path))
            bat_runs.append(bench_batches(mcap_path))
            dec_runs.append(bench_decode(mcap_path))
            rep_runs.append(bench_replay(mcap_path, folder))
        n_blf, t_blf = min(blf_runs, key=lambda r: r[1])
        n_bat, t_bat = min(bat_runs, key=lambda r: r[1])
        n_dec, t_dec = min(dec_runs, key=lambda r: r[1])
        n_rep, plots, t_rep = min(rep_runs, key=lambda r: r[2])
        assert n_blf == n_bat == n_dec == n_rep == frames, (n_blf, n_bat, n_dec, n_rep, frames)
        blf_rate, bat_rate, dec_rate = n_blf / t_blf, n_bat / t_bat, n_dec / t_dec
        rep_rate = n_rep / t_rep
        print(f"BLFReader bare read:          {blf_rate:12,.0f} frames/s")
        print(f"MCAP inputs, batched:         {bat_rate:12,.0f} records/s = {bat_rate / blf_rate:5.2f} x BLF")
        print(f"MCAP inputs, one by one:      {dec_rate:12,.0f} records/s = {dec_rate / blf_rate:5.2f} x BLF")
        print(f"replay (decode+pipeline+CSV): {rep_rate:12,.0f} records/s = {rep_rate / blf_rate:5.2f} x BLF")
        print(f"  {plots} plots; chain + pipeline ~{1e6 / rep_rate - 1e6 / bat_rate:.2f} us/record")
        for label, per_s in (("2 kHz total", 2000), ("2+2 kHz", 4000)):
            hour = 3600 * per_s / rep_rate
            mark = "ok" if hour < 30 else "OVER 30 s"
            print(f"one hour at {label:<11}: {hour:6.1f} s to reprocess (extrapolated) [{mark}]; "
                  f"with --jobs 2 over two files ~{hour / 2:5.1f} s")
        w_rate, cpu_share = bench_writer(folder / "w", min(frames, 200_000))
        print(
            f"writer: {w_rate:12,.0f} raw records/s (+1 sample each); CPU at 2+2 kHz raw + samples: "
            f"{cpu_share * 100:.1f} % of one core"
        )
        bench_serial(folder / "serial", args.seconds)
        if args.hour:
            bench_hour(folder / "hour")


if __name__ == "__main__":
    main()
