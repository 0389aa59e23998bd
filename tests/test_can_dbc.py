"""A CAN frame layout from a DBC file (cantools), through python-can's virtual interface."""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from stemflex.config.sources import CalibrationSettings, CanSourceSettings, DbcSettings, FieldSettings
from stemflex.drivers.chain import SignalChain
from stemflex.drivers.decode_can import DbcDecoder
from stemflex.drivers.records import CanFlags, RawRecord, RecordKind, Rejection, Signal
from stemflex.drivers.source import make_source

DBC = """VERSION ""
BS_:
BU_: CART
BO_ 1280 LoadCell: 8 CART
 SG_ Force : 0|32@1- (0.001,0) [-500|500] "N" CART
 SG_ Travel : 32|24@1+ (0.01,0) [0|100000] "mm" CART
"""


def test_dbc_layout_decodes_and_rejects(tmp_path: Path):
    dbc = tmp_path / "cart.dbc"
    dbc.write_text(DBC)
    db = cantools.database.load_file(str(dbc))
    settings = CanSourceSettings(
        name="dbc", interface="virtual", channel="dbc-test",
        dbc=DbcSettings(file=dbc, signals={
            "Force": FieldSettings(role="force", unit="N", min=-400.0, max=400.0),
            "Travel": FieldSettings(role="position", unit="mm"),
        }),
    )
    values = [(1.5, 10.0), (2.25, 20.5), (450.0, 30.0)]  # the last one beyond the configured range
    with make_source(settings) as src, can.Bus(interface="virtual", channel="dbc-test") as tx:
        for f, x in values:
            data = db.encode_message("LoadCell", {"Force": f, "Travel": x})
            tx.send(can.Message(arbitration_id=1280, data=data, is_extended_id=False))
        tx.send(can.Message(arbitration_id=1280, data=b"\x01\x02", is_extended_id=False))  # short
        tx.send(can.Message(arbitration_id=0x7FF, data=b"\x00" * 8, is_extended_id=False))  # not in the DBC
        records = [src.recv(1.0) for _ in range(5)]
    chain = SignalChain([settings], CalibrationSettings(tare_at_start=False))
    out = [chain.feed("dbc", r) for r in records]
    good = [o for o in out if not isinstance(o, Rejection)]
    assert [[(s.signal, s.value) for s in o] for o in good] == [
        [(Signal.POSITION, pytest.approx(10.0)), (Signal.FORCE, pytest.approx(1.5))],
        [(Signal.POSITION, pytest.approx(20.5)), (Signal.FORCE, pytest.approx(2.25))],
    ]
    assert chain.counters() == {"out_of_range": 1, "wrong_dlc": 1, "unknown_id": 1}


@settings(max_examples=200, deadline=None)
@given(st.sampled_from([1280, 1281, 0x7FF]), st.binary(max_size=12), st.booleans())
def test_dbc_decoder_never_raises_on_arbitrary_frames(tmp_path_factory, can_id: int, data: bytes, err: bool):
    dbc = tmp_path_factory.getbasetemp() / "prop.dbc"
    if not dbc.exists():
        dbc.write_text(DBC)
    force = FieldSettings(role="force", unit="N", min=-400.0, max=400.0)
    cfg = CanSourceSettings(name="dbc", interface="virtual", channel="unused",
                            dbc=DbcSettings(file=dbc, signals={"Force": force}))
    flags = CanFlags.ERROR_FRAME if err else CanFlags.NONE
    out = DbcDecoder(cfg).decode(RawRecord(RecordKind.CAN_FRAME, 1, 1, data, can_id, len(data), flags))
    if not isinstance(out, Rejection):
        assert can_id == 1280 and len(data) == 8 and not err
        assert out.force == int.from_bytes(data[:4], "little", signed=True) * 0.001 and abs(out.force) <= 400
