"""The page's table of flags (daemon/web/static/flags.js) against the flags the daemon can raise:
each has words and either a new run of the plot can help with it or it has its own advice, so a
new flag cannot reach the operator's "what next" line without them."""

from __future__ import annotations

import json
import re
from pathlib import Path

from stemflex.daemon.pipeline.output_topics import ResultMessage
from stemflex.daemon.pipeline.plot_record import PLOT_FLAGS
from stemflex.daemon.service.live_sink import RECORDING_OUTAGE
from stemflex.solver.flags import FLAG_NAMES

FLAGS_JS = Path(__file__).resolve().parent.parent / "daemon" / "web" / "static" / "flags.js"
PREFIX = "const FLAGS = "


def _table() -> dict[str, dict]:
    text = FLAGS_JS.read_text()
    body = text[text.index(PREFIX) + len(PREFIX) : text.rindex("}") + 1]
    return json.loads(body)


def test_every_flag_the_daemon_raises_has_words_and_advice() -> None:
    raised = {*PLOT_FLAGS, *FLAG_NAMES.values(), RECORDING_OUTAGE}
    table = _table()
    assert set(table) == raised, (sorted(raised - set(table)), sorted(set(table) - raised))
    fields = set(ResultMessage.model_fields)
    for name, entry in table.items():
        assert set(entry) <= {"text", "again", "advice", "covered_by"}, name
        assert isinstance(entry["text"], str) and entry["text"].strip(), name
        if entry.get("again"):
            assert entry["again"] is True and "advice" not in entry, name
        else:
            assert isinstance(entry.get("advice"), str) and entry["advice"].strip(), name
        placeholders = set(re.findall(r"\{(\w+)\}", entry.get("advice", "")))
        assert placeholders <= fields, (name, placeholders - fields)  # values the /result carries
        assert set(entry.get("covered_by", [])) <= raised - {name}, name


def test_a_new_run_helps_with_a_disturbed_row_not_with_what_was_declared() -> None:
    table = _table()
    again = {name for name, entry in table.items() if entry.get("again")}
    assert {"noise_high", "dropout", "encoder_backwards", "peak_spread_high", "tare_in_plot"} <= again
    declared = {"friction_unresolved", "near_buckling", "loads_outside_checked", "outside_hifi_table",
                "loads_not_modelled", "geometry_invalid"}  # fmt: skip
    assert not declared & again
    friction = table["friction_unresolved"]["advice"]
    assert "{bar_friction}" in friction and "stemflex calibrate-friction" in friction
    assert "weigh the heads" in table["near_buckling"]["advice"]
    hifi = (FLAGS_JS.parents[3] / "docs" / "hifi.md").read_text()
    assert "`stemflex calibrate-friction`" in hifi  # the advice's reference is there
