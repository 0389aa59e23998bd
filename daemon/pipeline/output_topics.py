"""The pipeline's output topics (JSON with JSON schemas, so Foxglove can open and plot them).

Every output's ``log_time`` is the host monotonic clock in ns of the input that produced it.
Units: forces N, positions mm, times s (``t_s``, host monotonic) or ns (``*_ns``).
"""

from __future__ import annotations

from typing import Any

from stemflex.daemon.log.topics import JsonTopic, object_schema

_NUM = {"type": "number"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_STR = {"type": "string"}
_INT = {"type": "integer"}
_INT_OR_NULL = {"type": ["integer", "null"]}


def _sample_schema(title: str, value_key: str, unit: str) -> dict[str, Any]:
    return object_schema(
        title,
        {
            "source": _STR,
            "t_s": {"type": "number", "description": "host monotonic time, s"},
            "device_t_s": {"type": ["number", "null"], "description": "device clock, s"},
            value_key: {"type": "number", "description": unit},
        },
        ["source", "t_s", value_key],
    )


SAMPLES_FORCE = JsonTopic(
    "/samples/force", "stemflex.ForceSample", _sample_schema("Horizontal bar force Fx", "force_n", "N")
)
SAMPLES_POSITION = JsonTopic(
    "/samples/position", "stemflex.PositionSample", _sample_schema("Bar travel", "position_mm", "mm")
)
REJECTION = JsonTopic(
    "/rejection",
    "stemflex.Rejection",
    object_schema(
        "A raw record kept but not decoded",
        {"source": _STR, "reason": _STR, "detail": _STR, "t_mono_ns": _INT},
        ["source", "reason"],
    ),
)
CALIBRATION = JsonTopic(
    "/calibration",
    "stemflex.Calibration",
    object_schema(
        "The signal chain's calibration (at start and after each tare)",
        {"cause": {"type": "string", "enum": ["start", "tare"]}, "calibration": {"type": "object"}},
        ["cause", "calibration"],
    ),
)
PLOT = JsonTopic(
    "/plot",
    "stemflex.PlotEvent",
    object_schema(
        "A plot started or ended",
        {
            "event": {"type": "string", "enum": ["start", "end"]},
            "plot_id": _STR,
            "t_mono_ns": _INT,
            "t_wall_ns": _INT,
            "reason": _STR,
            "length_mm": _NUM,
            "height_mm": _NUM,
            "spacing_mm": _NUM,
            "beams": _INT_OR_NULL,
            "samples": _INT,
        },
        ["event", "plot_id", "t_mono_ns"],
    ),
)
PEAKS = JsonTopic(
    "/peaks",
    "stemflex.Peaks",
    object_schema(
        "The stem peaks found in a plot (Fx against bar travel) and the first m used",
        {
            "plot_id": _STR,
            "x_mm": {"type": "array", "items": _NUM},
            "fx_n": {"type": "array", "items": _NUM},
            "t_s": {"type": "array", "items": _NUM},
            "used": {"type": "integer", "description": "the first m peaks are averaged"},
            "noise_n": _NUM_OR_NULL,
            "prominence_n": _NUM_OR_NULL,
        },
        ["plot_id", "x_mm", "fx_n"],
    ),
)
RESULT = JsonTopic(
    "/result",
    "stemflex.PlotResult",
    object_schema(
        "A plot's EI and its quality flags",
        {
            "plot_id": _STR,
            "length_mm": _NUM,
            "height_mm": _NUM,
            "spacing_mm": _NUM,
            "spacing_estimated_mm": _NUM_OR_NULL,
            "beams": _INT_OR_NULL,
            "peaks_found": _INT,
            "u": _INT_OR_NULL,
            "m": _INT_OR_NULL,
            "fx_peak_n": _NUM_OR_NULL,
            "f_peak_n": _NUM_OR_NULL,
            "ei_n_mm2": _NUM_OR_NULL,
            "noise_n": _NUM_OR_NULL,
            "spread": {"type": ["number", "null"], "description": "relative std of the m peaks"},
            "model": _STR,
            "flags": {"type": "array", "items": _STR},
            "error": _STR,
            "end_reason": _STR,
        },
        ["plot_id", "flags"],
    ),
)

OUTPUT_TOPICS = (SAMPLES_FORCE, SAMPLES_POSITION, REJECTION, CALIBRATION, PLOT, PEAKS, RESULT)
