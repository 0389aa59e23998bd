"""The names, schemas and codecs of what goes into a stemflex MCAP log.

Clock: every message's ``log_time`` is the host *monotonic* clock in ns (the pipeline's timeline,
which never jumps); raw records also carry the wall clock (``publish_time`` and the record itself),
and the ``clock`` metadata record gives wall - monotonic at the file's start.

Inputs (what replay feeds back into the pipeline): ``/raw/<source>`` (``RawRecord.encode()`` bytes,
message encoding ``stemflex.raw.v1``, no schema: the layout is in the channel metadata),
``/control`` and ``/gap`` (JSON). Outputs are JSON topics with JSON schemas, defined by their
producers as :class:`JsonTopic` constants; ``/log`` uses Foxglove's ``foxglove.Log`` schema so a log
viewer shows it as a log panel.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

RAW_TOPIC_PREFIX = "/raw/"
RAW_ENCODING = "stemflex.raw.v1"
RAW_LAYOUT = (
    "little-endian <BqqIBBH header: kind (1 serial line, 2 CAN frame), host_mono_ns, host_wall_ns, "
    "can_id, dlc, flags (1 extended, 2 remote, 4 error, 8 FD), data length; then the data bytes"
)
JSON_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
PROFILE = "stemflex"

# metadata record names (each value is a dict[str, str]; nested JSON goes in as a string)
METADATA_SETTINGS = "settings"  # {"json": <effective settings as JSON>}
METADATA_SOFTWARE = "software"  # {"version": ..., "host": ..., "python": ...}
METADATA_CALIBRATION = "calibration"  # {"json": <SignalChain.calibration() as JSON>}
# {"wall_minus_mono_ns", "started_wall_ns", "file_index", "file_name" (as written), "previous_file"}
METADATA_CLOCK = "clock"
# {channel id: JSON of topic, message_encoding, schema_name, schema_encoding, schema}: the channel
# table outside the chunks (rewritten as channels appear), so losing a chunk never loses the names
METADATA_CHANNELS = "channels"


def encode_channel_entry(
    topic: str, message_encoding: str, schema_name: str, schema_encoding: str, schema: bytes
) -> str:
    return json.dumps(
        {
            "topic": topic,
            "message_encoding": message_encoding,
            "schema_name": schema_name,
            "schema_encoding": schema_encoding,
            "schema": schema.decode(),
        },
        separators=(",", ":"),
    )


def raw_topic(source_name: str) -> str:
    """The raw input topic of a source (``/raw/<source>``)."""
    if not source_name or "/" in source_name:
        raise ValueError(f"source name must be a plain name, not {source_name!r}")
    return RAW_TOPIC_PREFIX + source_name


def source_of(topic: str) -> str | None:
    """The source name of a raw topic, None for any other topic."""
    return topic[len(RAW_TOPIC_PREFIX) :] if topic.startswith(RAW_TOPIC_PREFIX) else None


def _finite(value: Any) -> Any:
    """A copy with NaN/inf replaced by None (JSON has no NaN; viewers reject it)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _default(value: Any) -> Any:
    """numpy scalars and arrays, sets, enums: what producers hand over besides plain JSON types."""
    tolist = getattr(value, "tolist", None)
    if tolist is not None:
        return tolist()
    if isinstance(value, set | frozenset):
        return sorted(value)
    if hasattr(value, "value"):  # enum members
        return value.value
    raise TypeError(f"cannot encode {type(value).__name__} as JSON")


_ENCODER = json.JSONEncoder(
    separators=(",", ":"), ensure_ascii=False, check_circular=False, allow_nan=False, default=_default
)


def encode_json(message: dict[str, Any]) -> bytes:
    """Compact UTF-8 JSON; non-finite floats become null (the rare path pays for the check)."""
    try:
        return _ENCODER.encode(message).encode()
    except ValueError:  # NaN or inf somewhere
        return _ENCODER.encode(_finite(json.loads(json.dumps(message, default=_default)))).encode()


def decode_json(data: bytes) -> dict[str, Any]:
    return json.loads(data)


@dataclass(frozen=True)
class JsonTopic:
    """A JSON topic and its JSON schema (Foxglove opens channels with ``jsonschema`` schemas)."""

    name: str
    schema_name: str
    schema: dict[str, Any] = field(hash=False, compare=False)

    def __post_init__(self) -> None:
        if not self.name.startswith("/"):
            raise ValueError(f"topic name must start with '/': {self.name!r}")

    def schema_bytes(self) -> bytes:
        return json.dumps(self.schema, separators=(",", ":")).encode()


def object_schema(title: str, properties: dict[str, Any], required: list[str]) -> dict[str, Any]:
    """A JSON-schema object (draft 2020-12), the form Foxglove reads for a JSON channel."""
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": properties,
        "required": required,
    }


CONTROL = JsonTopic(
    "/control",
    "stemflex.ControlEvent",
    object_schema(
        "A control input: plot start/end, tare",
        {
            "kind": {"type": "string", "enum": ["plot_start", "plot_end", "tare"]},
            "t_mono_ns": {"type": "integer", "description": "host monotonic clock, ns"},
            "t_wall_ns": {"type": "integer", "description": "host wall clock, ns since the epoch"},
            "plot_id": {"type": ["string", "null"]},
            "overrides": {"type": ["object", "null"], "description": "length_mm height_mm spacing_mm beams"},
            "extra": {"type": ["object", "null"], "description": "the plot plan's other columns"},
            "reason": {"type": ["string", "null"]},
        },
        ["kind", "t_mono_ns"],
    ),
)

GAP = JsonTopic(
    "/gap",
    "stemflex.Gap",
    object_schema(
        "A stretch of time in which a source delivered nothing (lost, reopening)",
        {
            "source": {"type": "string", "description": "the source that was lost"},
            "start_mono_ns": {"type": "integer"},
            "end_mono_ns": {"type": ["integer", "null"]},
            "reason": {"type": "string"},
        },
        ["source"],
    ),
)

# foxglove.Log: https://docs.foxglove.dev/docs/visualization/message-schemas/log
LOG_LEVELS = {"DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "CRITICAL": 5}
LOG = JsonTopic(
    "/log",
    "foxglove.Log",
    object_schema(
        "A log message (foxglove.Log)",
        {
            "timestamp": {
                "type": "object",
                "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
                "required": ["sec", "nsec"],
            },
            "level": {"type": "integer", "minimum": 0, "maximum": 5, "description": "1 DEBUG ... 5 FATAL"},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0},
        },
        ["timestamp", "level", "message", "name", "file", "line"],
    ),
)

INPUT_TOPICS = (CONTROL.name, GAP.name)  # plus every /raw/<source>


def log_message(
    level_name: str, message: str, name: str, wall_ns: int, file: str = "", line: int = 0
) -> dict[str, Any]:
    """A ``foxglove.Log`` message (timestamp in wall-clock sec/nsec, as log viewers expect)."""
    return {
        "timestamp": {"sec": wall_ns // 1_000_000_000, "nsec": wall_ns % 1_000_000_000},
        "level": LOG_LEVELS.get(level_name, 0),
        "message": message,
        "name": name,
        "file": file,
        "line": line,
    }
