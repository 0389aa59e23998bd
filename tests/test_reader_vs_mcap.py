"""The tolerant reader against the mcap package's own reader on intact files: the same messages
(channel, schema, times, bytes) in the same order, the same metadata; and the batched inputs hold
exactly the raw records the package reads."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader
from stemflex.daemon.log.batches import input_batches
from stemflex.daemon.log.reader import McapScan, read_metadata
from stemflex.drivers.records import RawRecord

DATA = Path(__file__).resolve().parents[1] / "replay_data"
SESSIONS = sorted(DATA.glob("*.mcap"))


def _package_messages(path: Path) -> list[tuple]:
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        return [
            (ch.id, ch.topic, ch.message_encoding, dict(ch.metadata), schema.name if schema else "",
             schema.data if schema else b"", m.log_time, m.publish_time, bytes(m.data))
            for schema, ch, m in reader.iter_messages(log_time_order=False)
        ]  # fmt: skip


@pytest.mark.parametrize("path", SESSIONS, ids=lambda p: p.stem)
def test_messages_and_metadata_equal_the_mcap_reader(path: Path) -> None:
    scan = McapScan(path)
    ours = [
        (m.channel.id, m.topic, m.channel.message_encoding, m.channel.metadata, m.channel.schema_name,
         m.channel.schema, m.log_time_ns, m.publish_time_ns, bytes(m.data))
        for m in scan.messages()
    ]  # fmt: skip
    theirs = _package_messages(path)
    assert len(ours) > 1000
    assert ours == theirs
    assert scan.report.ok and scan.report.messages == len(theirs)
    with open(path, "rb") as fh:
        package_metadata = {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}
    assert read_metadata(path) == package_metadata


@pytest.mark.parametrize("path", SESSIONS, ids=lambda p: p.stem)
def test_batched_raw_records_equal_the_mcap_reader(path: Path) -> None:
    chunks: dict[str, int] = {}
    ours = []
    for kind, _t, _source, batch in input_batches(McapScan(path), chunks):
        if kind == "raw":
            ours += [(batch.source_name(i), batch.record(i)) for i in range(len(batch))]
    theirs = [
        (topic.removeprefix("/raw/"), RawRecord.decode(data))
        for _id, topic, _enc, _md, _sn, _s, _lt, _pt, data in _package_messages(path)
        if topic.startswith("/raw/")
    ]
    assert ours == theirs
    assert chunks.get("indexed", 0) > 0  # the fast path was taken
