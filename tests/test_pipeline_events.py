"""ControlEvent: the JSON form recorded on /control and read back by replay, and what it refuses."""

from __future__ import annotations

import json

import pytest
from stemflex.daemon.log.control_events import ControlEvent, ControlEventError


def test_json_round_trip_of_each_kind() -> None:
    events = [
        ControlEvent.plot_start("W-101", 5, 7, {"length_mm": 800, "beams": 7}, {"rep": "1", "entry": "A, B"}),
        ControlEvent.plot_end(9, 11, "next"),
        ControlEvent.plot_end(9, 11),
        ControlEvent.tare(13, 15),
    ]
    for event in events:
        text = event.to_json()
        assert ControlEvent.from_json(text) == event
        assert ControlEvent.from_json(text.encode()) == event
    start = json.loads(events[0].to_json())
    assert start == {
        "kind": "plot_start", "t_mono_ns": 5, "t_wall_ns": 7, "plot_id": "W-101",
        "overrides": {"length_mm": 800.0, "beams": 7}, "extra": {"rep": "1", "entry": "A, B"},
    }  # fmt: skip
    assert json.loads(events[2].to_json())["reason"] == "command"  # the default end reason


START = {"kind": "plot_start", "t_mono_ns": 1, "t_wall_ns": 1, "plot_id": "A"}


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"kind": "plot_pause", "t_mono_ns": 1, "t_wall_ns": 1}, "unknown control event kind"),
        ({"kind": "plot_start", "t_mono_ns": 1, "t_wall_ns": 1}, "plot_id must not be empty"),
        ({**START, "plot_id": "a\nb"}, "not printable text: U\\+000A"),
        ({**START, "overrides": {"width_mm": 3}}, "unknown plot override 'width_mm'"),
        ({**START, "overrides": {"spacing_mm": -1}}, r"finite length in \(0, 1000\] mm"),
        ({**START, "overrides": {"beams": 2.5}}, "whole number"),
        ({"kind": "plot_end", "t_mono_ns": 1, "t_wall_ns": 1, "reason": "lunch"}, "unknown plot_end reason"),
        ({"kind": "tare", "t_mono_ns": 1.5, "t_wall_ns": 1}, "t_mono_ns must be an integer"),
        ({"kind": "tare", "t_mono_ns": 1}, "lacks 't_wall_ns'"),
        ({"kind": "tare", "t_mono_ns": 1, "t_wall_ns": 1, "colour": "red"}, "unknown control event keys"),
        ({"kind": "tare", "t_mono_ns": 1, "t_wall_ns": 1, "reason": "x"}, "tare takes no reason"),
    ],
)
def test_invalid_events_are_refused_with_a_reason(data: dict, message: str) -> None:
    with pytest.raises(ControlEventError, match=message):
        ControlEvent.from_dict(data)


def test_not_json_is_refused() -> None:
    with pytest.raises(ControlEventError, match="not JSON"):
        ControlEvent.from_json("{plot")
    with pytest.raises(ControlEventError, match="JSON object"):
        ControlEvent.from_json("[1, 2]")
