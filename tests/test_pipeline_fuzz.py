"""Any sequence of inputs (garbage lines, events in any order, gaps) never stops the pipeline, and
every plot that was started gives exactly one row."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st
from stemflex.config.processing import ProcessingSettings
from stemflex.config.sources import CalibrationSettings, socem_settings
from stemflex.daemon.log.control_events import ControlEvent
from stemflex.daemon.pipeline.core import Pipeline
from stemflex.daemon.results.memory_sink import MemorySink
from stemflex.drivers.acquisition import Gap
from stemflex.drivers.chain import SignalChain
from stemflex.drivers.records import RawRecord, RecordKind

LINE = st.one_of(
    st.binary(max_size=30),
    st.builds(
        lambda x, f, t: f"{x:.2f}|{f:.3f}|{t}".encode(),
        st.floats(-5, 50, allow_nan=False),
        st.floats(-600, 600, allow_nan=False),
        st.integers(0, 10**7),
    ),
    st.sampled_from([b"Started!", b"Stopped!", b"", b"1.00|2.000", b"nan|inf|3"]),
)
OVERRIDES = [{}, {"beams": 3}, {"height_mm": 400.0}]  # the last is taller than the stems: unsolvable
STEP = st.one_of(
    st.tuples(st.just("raw"), LINE),
    st.tuples(st.just("start"), st.sampled_from(["A", "B", "C"]), st.sampled_from(OVERRIDES)),
    st.tuples(st.just("end"), st.sampled_from(["command", "idle", "next", "interrupted", "source_lost"])),
    st.tuples(st.just("tare")),
    st.tuples(st.just("gap")),
)


@settings(max_examples=40, deadline=None)
@given(steps=st.lists(STEP, max_size=120), dt_ns=st.integers(1, 50_000_000))
def test_arbitrary_inputs_never_raise_and_each_plot_gives_one_row(steps: list[tuple], dt_ns: int) -> None:
    sink = MemorySink()
    chain = SignalChain([socem_settings("/dev/null")], CalibrationSettings(tare_samples=3))
    pipeline = Pipeline(ProcessingSettings(), sink, chain=chain)
    mono, started = 10**9, []
    for step in steps:
        mono += dt_ns
        wall = mono + 1_700_000_000_000_000_000
        if step[0] == "raw":
            pipeline.on_raw("socem", RawRecord(RecordKind.SERIAL_LINE, mono, wall, step[1]))
        elif step[0] == "start":
            started.append((step[1], step[2]))
            pipeline.on_control(ControlEvent.plot_start(step[1], mono, wall, step[2]))
        elif step[0] == "end":
            pipeline.on_control(ControlEvent.plot_end(mono, wall, step[1]))
        elif step[0] == "tare":
            pipeline.on_control(ControlEvent.tare(mono, wall))
        else:
            gap = Gap("socem", mono - dt_ns, mono, "lost")
            pipeline.on_gap(gap)
    pipeline.finish(mono + 1)
    assert [row["plot_id"] for row in sink.rows] == [plot_id for plot_id, _ in started]  # in start order
    assert pipeline.status()["state"] == "idle"
    for row, (_, overrides) in zip(sink.rows, started, strict=True):
        if row["ei_n_mm2"]:  # a solved plot: a positive, finite EI
            assert 0 < float(row["ei_n_mm2"]) < float("inf")
        else:  # an unsolved one says why
            assert row["flags"] != ""
        if overrides.get("height_mm") == 400.0:  # taller than the stems: never solved
            assert row["ei_n_mm2"] == "" and float(row["height_mm"]) == 400.0
