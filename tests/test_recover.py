"""Reading and repairing damaged logs: a writer killed with SIGKILL, a torn tail, a corrupted chunk."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

from mcap.reader import make_reader
from mcap_support import can_record
from stemflex.config.recording import RecordingSettings
from stemflex.daemon.cli import main as cli_main
from stemflex.daemon.log.reader import McapScan, read_metadata
from stemflex.daemon.log.recovery import is_complete, recover, repair_in_place, unfinished_files
from stemflex.daemon.log.writer import LogWriter
from stemflex.drivers.records import RawRecord

META = {"settings": {"json": "{}"}}

WRITER_SCRIPT = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from stemflex.config.recording import RecordingSettings
    from stemflex.daemon.log.writer import LogWriter
    from stemflex.drivers.records import RawRecord, RecordKind
    w = LogWriter(RecordingSettings(flush_interval_s=0.2, chunk_bytes=8192), Path(sys.argv[1]),
                  {"settings": {"json": "{}"}})
    print(w.current_path, flush=True)
    i, last = 0, w.last_flush_mono
    while True:
        now = w.last_flush_mono  # the flusher sets it under the writer's lock, before it writes the chunk
        w.write_raw("can0", RawRecord(RecordKind.CAN_FRAME, time.monotonic_ns(), time.time_ns(),
                                      i.to_bytes(8, "little"), 0x100, 8))
        if now != last and i >= 2:
            # that flush took the lock after the check before record i - 1, so it holds records
            # 0..i-2, and it was written to the file before write_raw(i) got the lock
            print(i - 2, flush=True)
        i, last = i + 1, now
        time.sleep(0.0002)
    """
)


def _indices(path: Path) -> list[int]:
    return [int.from_bytes(RawRecord.decode(m.data).data, "little") for m in McapScan(path).messages()]


def _log(tmp_path: Path, n: int = 20_000, chunk_bytes: int = 16 * 1024) -> Path:
    with LogWriter(RecordingSettings(chunk_bytes=chunk_bytes), tmp_path / "data", META) as w:
        for i in range(n):
            w.write_raw("can0", can_record(i))
    return w.files[0]


def test_a_writer_killed_with_sigkill_is_repaired_up_to_its_last_flush(tmp_path: Path) -> None:
    """What a periodic flush put on disk survives SIGKILL; how recent that is (the flush latency
    under load) is a figure of benchmarks/bench_flush_latency.py, not of this test."""
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER_SCRIPT, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    watchdog = threading.Timer(120.0, proc.kill)  # a writer that never flushes: EOF below, the test fails
    watchdog.start()
    try:
        path = Path(proc.stdout.readline().strip())  # type: ignore[union-attr]
        flushed = [int(proc.stdout.readline()) for _ in range(3)]  # type: ignore[union-attr]
        os.kill(proc.pid, signal.SIGKILL)  # right after the third flush the writer reported
        proc.wait(timeout=60)
    finally:
        watchdog.cancel()
        if proc.poll() is None:
            proc.kill()
    assert flushed == sorted(flushed) and flushed[0] >= 0
    assert not is_complete(path) and unfinished_files(tmp_path) == [path]
    report = repair_in_place(path)
    assert is_complete(path) and unfinished_files(tmp_path) == []
    assert report.kept_damaged is None  # only the tail was torn: nothing worth keeping
    got = _indices(path)
    assert got == list(range(len(got)))  # consecutive from the first: no hole
    assert len(got) > flushed[-1]  # every record of the last reported flush is in the file
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary.statistics.message_count == len(got) == report.messages
    assert read_metadata(path)["settings"] == META["settings"]
    assert report.end_ns == max(m.log_time_ns for m in McapScan(path).messages())


def test_truncated_file_reads_up_to_the_cut(tmp_path: Path) -> None:
    path = _log(tmp_path)
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    cut = chunks[5].chunk_start_offset + chunks[5].chunk_length // 2  # in the middle of chunk 5
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(path.read_bytes()[:cut])
    scan = McapScan(torn)
    got = [int.from_bytes(RawRecord.decode(m.data).data, "little") for m in scan.messages()]
    with open(path, "rb") as fh:
        before = sum(1 for _ in make_reader(fh).iter_messages(ending_before=chunks[5].message_start_time))
    assert got == list(range(before))
    [damage] = scan.report.damage
    assert damage.kind == "truncated"
    c5 = chunks[5]
    assert (damage.lost_start_ns, damage.lost_end_ns) == (c5.message_start_time, c5.message_end_time)


def test_a_corrupted_chunk_is_skipped_and_its_loss_reported_exactly(tmp_path: Path) -> None:
    path = _log(tmp_path)
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        chunks = reader.get_summary().chunk_indexes
        bad = chunks[3]
        span = {"starting_at": bad.message_start_time, "ending_at": bad.message_end_time}
        in_bad = sum(1 for _ in reader.iter_messages(**span))
    data = bytearray(path.read_bytes())
    data[bad.chunk_start_offset + bad.chunk_length - 100] ^= 0xFF  # inside the compressed records
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data))
    out = tmp_path / "fixed.mcap"
    report = recover(broken, out)
    [damage] = report.damage
    assert damage.kind == "bad_chunk" and damage.lost_messages == in_bad
    assert report.messages == 20_000 - in_bad
    got = _indices(out)
    lost = set(range(20_000)) - set(got)
    assert len(lost) == in_bad and max(lost) - min(lost) == in_bad - 1  # one contiguous stretch
    assert got == sorted(got)


def test_broken_record_framing_resyncs_on_the_next_good_chunk(tmp_path: Path) -> None:
    path = _log(tmp_path)
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    data = bytearray(path.read_bytes())
    data[chunks[2].chunk_start_offset] = 0x77  # an opcode that does not exist
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data))
    scan = McapScan(broken)
    got = [int.from_bytes(RawRecord.decode(m.data).data, "little") for m in scan.messages()]
    assert scan.report.damage[0].kind == "bad_record"
    with open(path, "rb") as fh:
        after = list(make_reader(fh).iter_messages(starting_at=chunks[3].message_start_time))
    assert got[-len(after) :] == list(range(20_000 - len(after), 20_000))  # everything from chunk 3 on


def test_recover_and_info_commands(tmp_path: Path, capsys) -> None:
    path = _log(tmp_path, n=5000)
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    assert cli_main(["info", "--json", str(torn)]) == 7  # printed, and the status says: damaged
    info = json.loads(capsys.readouterr().out)
    assert info["complete"] is False and info["damage"]
    n_before = info["topics"]["/raw/can0"]
    assert 0 < n_before < 5000
    assert cli_main(["recover", str(torn)]) == 0
    out = capsys.readouterr().out
    assert f"{n_before} messages saved" in out
    assert cli_main(["info", "--json", str(torn)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["complete"] is True and info["damage"] == [] and info["topics"] == {"/raw/can0": n_before}
    assert cli_main(["recover", str(torn)]) == 0
    assert "nothing to do" in capsys.readouterr().out
    assert cli_main(["recover", str(tmp_path / "missing.mcap")]) == 3


def test_losing_the_chunk_that_defined_the_channels_loses_no_names(tmp_path: Path) -> None:
    path = _log(tmp_path)
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    first = chunks[0]  # holds the schema and channel records of /raw/can0
    data = bytearray(path.read_bytes())
    data[first.chunk_start_offset + first.chunk_length - 100] ^= 0xFF
    broken = tmp_path / "first.mcap"
    broken.write_bytes(bytes(data))
    out = tmp_path / "fixed.mcap"
    report = recover(broken, out)
    assert report.unknown_channel == 0 and [d.kind for d in report.damage] == ["bad_chunk"]
    got = _indices(out)
    assert got == list(range(20_000 - len(got), 20_000))  # everything after the first chunk, named
    assert {m.topic for m in McapScan(out).messages()} == {"/raw/can0"}


def test_a_file_still_being_written_is_not_repaired_under_its_writer(tmp_path: Path, capsys) -> None:
    w = LogWriter(RecordingSettings(), tmp_path, META)
    try:
        w.write_raw("can0", can_record(0))
        w.flush()
        live = w.current_path
        assert live is not None and not is_complete(live)
        assert unfinished_files(tmp_path) == []  # live, not unfinished: the service leaves it alone
        assert cli_main(["recover", str(live)]) == 2
        assert "being written" in capsys.readouterr().err
        assert cli_main(["recover", str(live), "-o", str(tmp_path / "copy.mcap")]) == 0  # a copy is fine
    finally:
        w.close()
    assert is_complete(live) and _indices(tmp_path / "copy.mcap") == [0]
