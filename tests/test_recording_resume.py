"""LogWriter on a real small disk that fills and is freed again: it resumes by itself, writes what
it held in order and the rest as one gap, and leaves no empty file behind its failed attempts."""

from __future__ import annotations

import contextlib
import json
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap_support import can_record, small_tmpfs
from stemflex.config.recording import RecordingSettings
from stemflex.daemon.log import topics as topics
from stemflex.daemon.log.reader import McapScan
from stemflex.daemon.log.recovery import is_complete
from stemflex.daemon.log.writer import MESSAGE_HEADER_BYTES, OUTAGE_GAP_REASON, LogWriter
from stemflex.drivers.records import RawRecord

META = {"settings": {"json": "{}"}, "software": {"version": "test"}}
HUNG_S = 30.0  # a bound for a hung test, never a measured quantity


def _indices(paths: list[Path]) -> tuple[list[int], list[dict]]:
    """The index each raw record carries, and the /gap messages, over all files in order."""
    got: list[int] = []
    gaps: list[dict] = []
    for path in paths:
        for m in McapScan(path).messages():
            if m.channel.topic == topics.GAP.name:
                gaps.append(json.loads(m.data))
            elif m.channel.topic.startswith(topics.RAW_TOPIC_PREFIX):
                got.append(int.from_bytes(RawRecord.decode(m.data).data, "little"))
    return got, gaps


def test_recording_resumes_after_a_full_disk_is_freed(tmp_path: Path) -> None:
    mount = tmp_path / "disk"
    with small_tmpfs(mount, 8 * 1024 * 1024) as mounted:
        if not mounted:
            pytest.skip("this machine does not let the test mount a tmpfs (a real small disk is needed)")
        filler = mount / "filler"
        free = shutil.disk_usage(mount).free
        filler.write_bytes(b"\0" * (free - 256 * 1024))  # 256 kB left, under the 1 MB reserve
        record_size = len(can_record(0).encode()) + MESSAGE_HEADER_BYTES
        held_records = 2000
        settings = RecordingSettings(
            min_free_bytes=1024 * 1024,
            flush_interval_s=0.05,
            compression="none",
            resume_interval_s=0.05,
            outage_buffer_bytes=held_records * record_size,
        )
        w = LogWriter(settings, mount, META)
        assert not w.healthy and w.stop_reason is not None and w.stop_reason.startswith("disk full")
        total = 5000
        for i in range(total):  # 2000 held, 3000 lost
            w.write_raw("can0", can_record(i))
        time.sleep(0.3)  # several attempts to resume while the disk is full: none leaves a file
        assert w.files == [] and sorted(p.name for p in mount.iterdir()) == ["filler"]
        assert w.lost_raw == total - held_records
        assert w.lost_between(can_record(2000).host_wall_ns, can_record(2000).host_wall_ns) == 3000
        assert w.lost_between(0, can_record(1999).host_wall_ns) == 0
        _free_and_resume(w, filler)
        for i in range(total, total + 100):
            w.write_raw("can0", can_record(i))
        w.close()
        [path] = w.files
        assert is_complete(path)
        got, gaps = _indices(w.files)
        assert got == [*range(held_records), *range(total, total + 100)]
        first, last = can_record(held_records), can_record(total - 1)
        assert gaps == [
            {
                "source": "can0",
                "start_mono_ns": first.host_mono_ns,
                "end_mono_ns": last.host_mono_ns,
                "reason": OUTAGE_GAP_REASON,
                "detail": "3000 raw records not kept while recording was stopped",
            }
        ]
        assert w.outages == 1 and w.stop_reason is None


@contextlib.contextmanager
def _nearly_full_disk(tmp_path: Path, room_bytes: int) -> Iterator[Path]:
    """A real 4 MB tmpfs filled but ``room_bytes``: yields the filler (unlink it to free the disk)."""
    mount = tmp_path / "tiny"
    with small_tmpfs(mount, 4 * 1024 * 1024) as mounted:
        if not mounted:
            pytest.skip("this machine does not let the test mount a tmpfs (a real ENOSPC is needed)")
        filler = mount / "filler"
        filler.write_bytes(b"\0" * (shutil.disk_usage(mount).free - room_bytes))
        yield filler


def _write_until_stopped(w: LogWriter, total: int = 0) -> int:
    """Raw records with indices from ``total`` until writing stops; the next index."""
    while w.healthy:
        w.write_raw("can0", can_record(total))
        total += 1
    return total


def _free_and_resume(w: LogWriter, filler: Path) -> None:
    filler.unlink()  # the operator frees the disk
    deadline = time.monotonic() + HUNG_S
    while not w.healthy:
        assert time.monotonic() < deadline, "the recording did not resume"
        time.sleep(0.02)


def test_a_real_enospc_mid_file_loses_no_record_that_was_held(tmp_path: Path) -> None:
    """Writes past a really full disk (no reserve): the chunk that failed is held with everything
    after it, so once space is back every record is in exactly one file, in order."""
    with _nearly_full_disk(tmp_path, 300 * 1024) as filler:
        settings = RecordingSettings(
            min_free_bytes=0, flush_interval_s=0.05, compression="none", chunk_bytes=16 * 1024,
            resume_interval_s=0.05,
        )  # fmt: skip
        w = LogWriter(settings, filler.parent, META)
        total = _write_until_stopped(w)
        assert "No space left" in (w.stop_reason or "")
        for _ in range(500):
            w.write_raw("can0", can_record(total))
            total += 1
        _free_and_resume(w, filler)
        w.close()
        assert not is_complete(w.files[0]) and is_complete(w.files[-1])
        got, gaps = _indices(w.files)  # the first is footerless: the scan reads its complete chunks
        assert got == list(range(total)) and gaps == [] and w.lost_raw == 0


def test_a_chunk_torn_by_a_full_disk_is_cut_off_so_its_records_are_in_one_file(tmp_path: Path) -> None:
    """The first chunk meets a disk with room for a part of it: the write is short, then ENOSPC.
    The torn chunk is uncompressed, so its first records would frame for a scan; they are held
    for the next file, so the first file must end before the chunk, not inside it."""
    with _nearly_full_disk(tmp_path, 24 * 1024) as filler:
        # a chunk of 64 kB (filled in milliseconds, before a timed flush) meets 24 kB of room
        settings = RecordingSettings(
            min_free_bytes=0, flush_interval_s=1.0, compression="none", chunk_bytes=64 * 1024,
            resume_interval_s=0.05,
        )  # fmt: skip
        w = LogWriter(settings, filler.parent, META)
        total = _write_until_stopped(w)
        scan = McapScan(w.files[0])
        list(scan.messages())
        assert scan.report.damage == []  # it ends at a whole record: the torn chunk's part is gone
        _free_and_resume(w, filler)
        w.close()
        got, gaps = _indices(w.files)
        assert got == list(range(total)) and gaps == [] and w.lost_raw == 0
