"""Batched input reading gives exactly the inputs of the record-by-record reader, damaged files too."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from stemflex.daemon.log.batches import input_batches
from stemflex.daemon.log.reader import McapScan, decode_inputs

DATA = Path(__file__).resolve().parent.parent / "replay_data"
SESSIONS = sorted(DATA.glob("*.mcap"))


def _flat(path: Path, chunks: dict[str, int] | None = None) -> tuple[list[Any], Any]:
    """The inputs of input_batches with every batch opened into (kind, source, RawRecord)."""
    scan = McapScan(path)
    out: list[Any] = []
    for kind, t, source, payload in input_batches(scan, chunks):
        if kind == "raw":
            out += [("raw", payload.source_name(i), payload.record(i)) for i in range(len(payload))]
            assert t == int(payload.host_mono_ns[-1])  # a batch's time is its last record's
        else:
            out.append((kind, source, payload, t))
    return out, scan.report


def _reference(path: Path) -> tuple[list[Any], Any]:
    scan = McapScan(path)
    out = [("raw", s, p) if k == "raw" else (k, s, p, t) for k, t, s, p in decode_inputs(scan)]
    return out, scan.report


@pytest.mark.parametrize("path", SESSIONS, ids=[p.stem for p in SESSIONS])
def test_batches_hold_the_same_inputs_in_the_same_order(path: Path) -> None:
    chunks: dict[str, int] = {}
    got, report = _flat(path, chunks)
    want, want_report = _reference(path)
    assert got == want and report == want_report
    assert sum(1 for item in got if item[0] == "raw") > 1000
    assert chunks.get("indexed", 0) >= 3 and not chunks.get("walked")  # numpy over every chunk


def _chunk_indexes(path: Path) -> list[Any]:
    with open(path, "rb") as fh:
        return list(make_reader(fh).get_summary().chunk_indexes)


@pytest.mark.parametrize("damage", ["truncated", "bad_chunk", "bad_message_index"])
def test_damaged_copies_read_the_same(damage: str, tmp_path: Path) -> None:
    source = DATA / "socem_session.mcap"
    data = bytearray(source.read_bytes())
    chunks = _chunk_indexes(source)
    assert len(chunks) >= 3
    middle = chunks[len(chunks) // 2]
    if damage == "truncated":
        data = data[: len(data) * 2 // 3]
    elif damage == "bad_chunk":
        data[middle.chunk_start_offset + middle.chunk_length - 50] ^= 0xFF
    else:  # an offset in the message index after the middle chunk points elsewhere
        index_start = middle.chunk_start_offset + middle.chunk_length
        data[index_start + 9 + 6 + 16 + 8] ^= 0x01  # the second entry's offset, low byte
    copy = tmp_path / f"{damage}.mcap"
    copy.write_bytes(bytes(data))
    chunks_read: dict[str, int] = {}
    got, report = _flat(copy, chunks_read)
    want, want_report = _reference(copy)
    assert got == want and report == want_report
    if damage == "bad_message_index":
        assert report.ok and chunks_read["walked"] == 1  # the chunk whose index lies
    else:
        assert report.damage


def test_a_file_without_chunks_reads_the_same(tmp_path: Path) -> None:
    """MCAP allows messages outside chunks; their raw records are batched as those of chunks."""
    from mcap.writer import Writer
    from stemflex.daemon.log import topics as topics
    from stemflex.daemon.log.control_events import ControlEvent
    from stemflex.drivers.records import RawRecord, RecordKind

    path = tmp_path / "flat.mcap"
    records = [RawRecord(RecordKind.CAN_FRAME, 10 + i, 20 + i, bytes([i] * 8), 0x101, 8) for i in range(5)]
    with open(path, "wb") as fh:
        w = Writer(fh, use_chunking=False)
        w.start()
        raw = w.register_channel("/raw/can", topics.RAW_ENCODING, 0)
        schema = w.register_schema("x", "jsonschema", b"{}")
        control = w.register_channel("/control", "json", schema)
        for i, r in enumerate(records):
            w.add_message(raw, r.host_mono_ns, r.encode(), r.host_mono_ns)
            if i == 2:
                w.add_message(control, 13, ControlEvent.tare(13, 23).to_json().encode(), 13)
        w.finish()
    got, report = _flat(path)
    want, want_report = _reference(path)
    assert got == want and report == want_report
    assert [item[2] for item in got if item[0] == "raw"] == records


@pytest.mark.parametrize("bad", [None, "kind", "length"])
def test_records_back_to_back_decode_as_one_by_one(bad: str | None) -> None:
    """Records of one size filling a buffer (how replay joins a run of CAN frames) give the batch
    RawRecord.decode gives record by record, a refused record refused as it refuses it."""
    import numpy as np
    from stemflex.drivers.record_batch import RecordBatch
    from stemflex.drivers.records import RawRecord, RecordKind

    kind = RecordKind.CAN_FRAME
    t0 = 10**9
    records = [RawRecord(kind, t0 + i, 2 * t0 + i, bytes(range(i, i + 8)), 257 + i % 2, 8) for i in range(6)]
    blobs = [bytearray(r.encode()) for r in records]
    if bad == "kind":
        blobs[3][0] = 9  # no such RecordKind
    elif bad == "length":
        blobs[3][-10] = 7  # the header's data length (little-endian u16 at byte 23) says 7, not 8
        blobs[3][-9] = 0
    buffer = b"".join(bytes(b) for b in blobs)
    size = len(blobs[0])
    batch, refused = RecordBatch.from_encoded(
        buffer, np.arange(6) * size, np.full(6, size), np.zeros(6, np.intp), ("can",)
    )
    want = []
    for blob in blobs:
        try:
            want.append(RawRecord.decode(bytes(blob)))
        except ValueError:
            want.append(None)
    assert refused.tolist() == [w is None for w in want]
    kept = [w for w in want if w is not None]
    assert [batch.record(i) for i in range(len(batch))] == kept
    rows = np.arange(len(batch))
    assert batch.data_matrix(rows, 8).tolist() == [list(r.data) for r in kept]
    assert batch.data_matrix(rows[::-2], 5).tolist() == [list(r.data[:5]) for r in kept[::-2]]
