"""Source and calibration settings: the documented TOML examples load, mistakes are named."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from pydantic import ValidationError
from stemflex.config.settings import SettingsError, load_settings
from stemflex.config.sources import (
    CanFrameSettings,
    FieldSettings,
    LineProtocolSettings,
    profile_settings,
    socem_settings,
)
from stemflex.drivers.chain import SignalChain
from stemflex.drivers.records import RawRecord, RecordKind, Rejection, Signal

DOC = Path(__file__).resolve().parents[1] / "docs" / "drivers.md"


def _doc_toml() -> str:
    return "\n".join(re.findall(r"```toml\n(.*?)```", DOC.read_text(), flags=re.S))


def test_documented_toml_examples_load_and_build_a_chain(tmp_path: Path):
    cfg = tmp_path / "stemflex.toml"
    cfg.write_text(_doc_toml())
    settings, used = load_settings(cfg)
    assert used == cfg
    socem, bench, can = settings.sources
    # the written-out profile is the profile
    assert socem == socem_settings("/dev/ttyACM0").model_copy(update={"profile": None})
    assert bench.protocol.regex and bench.protocol.fields["x"].unit == "counts"
    assert can.interface == "socketcan" and can.filters[0].can_mask == 0x7F0
    assert can.frames[1].signals["encoder"].wrap and settings.calibration.counts_per_mm == 40.0
    chain = SignalChain(settings.sources, settings.calibration)
    line = RawRecord(RecordKind.SERIAL_LINE, 10**9, 0, b"F=2.0 X=400")
    chain.tare()  # nothing seen yet: pending, from the next forces
    out = [chain.feed("bench", line) for _ in range(50)][-1]
    assert not isinstance(out, Rejection)
    pos = [s for s in out if s.signal is Signal.POSITION]
    assert pos and pos[-1].value == 10.0  # 400 counts / 40 counts per mm


def test_unknown_keys_and_bad_values_are_named(tmp_path: Path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(_doc_toml().replace("max_line_bytes = 256", "max_line_byte = 256", 1))
    with pytest.raises(SettingsError) as exc:
        load_settings(cfg)
    assert "max_line_byte" in str(exc.value)
    with pytest.raises(ValidationError, match="unit 'furlong'"):
        FieldSettings(role="position", unit="furlong")
    with pytest.raises(ValidationError, match="exactly one of separator and regex"):
        LineProtocolSettings(separator="|", regex="(?P<a>.)", columns=["a"])
    with pytest.raises(ValidationError, match="not columns"):
        LineProtocolSettings(separator="|", columns=["a"], fields={"b": FieldSettings(role="force")})
    with pytest.raises(ValidationError, match="standard id"):
        CanFrameSettings(arbitration_id=0x800, signals={})
    with pytest.raises(ValidationError, match="need 8 bytes but dlc is 4"):
        CanFrameSettings(arbitration_id=1, dlc=4, signals={
            "f": {"role": "force", "start_byte": 4, "length": 4}})
    with pytest.raises(ValueError, match="unknown profile"):
        profile_settings("arduino", "/dev/ttyACM0")
