"""Every JSON message stemflex logs matches the JSON schema derived from its typed model, checked by
an independent validator (``jsonschema``): the bundled sessions (replay_data/*.mcap, logged before
the models) and a live run of the daemon as a subprocess (SOCEM emulator on a pty with garbage
lines, a tare and an unplugged device, so that every topic occurs). The live files must carry the
models' schemas, which is what Foxglove reads."""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

import pytest
from daemon_harness import Daemon
from gated_drive import HUNG_S, travel, wait_held
from jsonschema import Draft202012Validator
from stemflex.daemon.log import topics
from stemflex.daemon.log.reader import McapScan
from stemflex.daemon.pipeline import output_topics
from stemflex.drivers.emulators.player import PlayerConfig
from stemflex.drivers.emulators.socem import SocemEmulator
from stemflex.drivers.emulators.trace import PlotRun, Trace
from stemflex.solver.curve import force_curve

REPLAY_DATA = Path(__file__).resolve().parent.parent / "replay_data"
SESSIONS = sorted(REPLAY_DATA.glob("*.mcap"))
JSON_TOPICS = (topics.CONTROL, topics.GAP, topics.LOG, *output_topics.OUTPUT_TOPICS)
VALIDATORS = {t.name: Draft202012Validator(t.schema) for t in JSON_TOPICS}
PIPELINE_TOPICS = {t.name for t in output_topics.OUTPUT_TOPICS} | {"/control"}


def test_the_schemas_are_plain_jsonschema_objects() -> None:
    """Valid draft 2020-12, one object each, references inlined (Foxglove reads them as they are)."""
    for topic in JSON_TOPICS:
        Draft202012Validator.check_schema(topic.schema)
        assert topic.schema["type"] == "object" and topic.schema["properties"], topic.name
        text = json.dumps(topic.schema)
        assert "$ref" not in text and "$defs" not in text, topic.name
        assert json.loads(topic.schema_bytes()) == topic.schema


def test_a_message_that_breaks_its_model_breaks_its_schema() -> None:
    """The validator is not a rubber stamp: a missing field, a wrong type, an unknown key fail."""
    good = {"source": "socem", "t_s": 1.5, "device_t_s": None, "force_n": 0.25}
    VALIDATORS["/samples/force"].validate(good)
    for bad in (
        {k: v for k, v in good.items() if k != "force_n"},
        {**good, "force_n": "0.25"},
        {**good, "position_mm": 3.0},
    ):
        assert not VALIDATORS["/samples/force"].is_valid(bad)


def _validate(path: Path, schemas: dict[str, bytes] | None = None) -> Counter[str]:
    """Messages per JSON topic of a log, each validated against the schema of its model; the
    schemas the file carries go into ``schemas``."""
    counts: Counter[str] = Counter()
    for msg in McapScan(path).messages():
        channel = msg.channel
        if channel.message_encoding != topics.JSON_ENCODING:
            continue
        assert channel.schema_encoding == topics.SCHEMA_ENCODING, channel.topic
        body = json.loads(msg.data)
        validator = VALIDATORS[channel.topic]  # KeyError: a topic without a model
        if not validator.is_valid(body):
            raise AssertionError(f"{path.name} {channel.topic}: {next(validator.iter_errors(body)).message}")
        counts[channel.topic] += 1
        if schemas is not None:
            schemas[channel.topic] = channel.schema
    return counts


@pytest.mark.parametrize("path", SESSIONS, ids=[p.stem for p in SESSIONS])
def test_every_message_of_the_bundled_sessions_fits_its_schema(path: Path) -> None:
    """Logs written before the models: the derived schemas take what was logged (no field lost)."""
    assert PIPELINE_TOPICS - {"/rejection"} <= set(_validate(path))


def test_every_message_of_a_live_run_fits_its_schema(tmp_path: Path) -> None:
    trace = Trace.from_curve(force_curve(180.0, 160.0, 25.0, 6, 2.0e5))
    speed = 200.0
    config = PlayerConfig(
        rate_hz=500.0, speed_mm_s=speed, noise_n=0.02, seed=5, garbage_rate=0.01, gated=True
    )
    emulator = SocemEmulator([PlotRun(trace, 0.5)], config)
    port = emulator.start()
    settings = tmp_path / "stemflex.toml"
    settings.write_text("[plots]\nlength_mm = 180.0\nheight_mm = 160.0\nspacing_mm = 25.0\nidle_end_s = 0\n")
    try:
        with Daemon(tmp_path, ["--config", str(settings), "--profile", "socem", "--port", port]) as daemon:
            daemon.start()
            wait_held(daemon.socket, emulator, 0, 0.254)  # the bar held at A1's start (gated)
            daemon.cli("tare")
            assert "started plot A1" in daemon.cli("plot", "start", "A1", "--beams", "6").stdout
            travel(daemon.socket, emulator, 0, 0.254)
            assert "ended plot A1" in daemon.cli("plot", "end").stdout
            emulator.unplug()
            time.sleep(0.4)  # away for a while (how long does not matter: any time away is a gap)
            emulator.replug()
            deadline = time.monotonic() + HUNG_S  # reopened with a 0.2 s backoff, then the gap is logged
            while "source_lost for" not in daemon.output() and time.monotonic() < deadline:
                time.sleep(0.1)
            rc, _ = daemon.terminate()
            assert rc == 0, daemon.output()
    finally:
        emulator.stop()
    counts: Counter[str] = Counter()
    schemas: dict[str, bytes] = {}
    for path in sorted(daemon.data_dir.glob("*.mcap")):
        counts += _validate(path, schemas)
    for topic, schema in schemas.items():  # what Foxglove reads: the models' schemas
        assert json.loads(schema) == VALIDATORS[topic].schema, topic
    assert set(counts) == set(VALIDATORS), counts  # every JSON topic occurred
    assert counts["/result"] == counts["/peaks"] == 1 and counts["/plot"] == 2
    assert counts["/calibration"] == 2  # at the start and after the tare
