"""The signal chain: raw records of the configured sources in, calibrated samples on one timeline out.

decode (per source) -> range checks (in the decoder) -> device clock aligned to the host timeline ->
position unwrapped (counter wrap-around, encoder resets), counts per mm, direction -> force tared,
load-cell scale, gain.

Deterministic: only the records (and the points in the stream where ``tare()`` is called) decide the
output, never the wall clock or chance, so a replayed log gives the same samples bit for bit.

Timeline: ``Sample.t_s`` is host monotonic seconds. For a record with a device time it is the aligned
time (device time mapped through the estimated offset and drift; never after the record's arrival,
monotonic per device clock); without a device time it is the record's arrival time.

Tare: at start (``tare_at_start``) from the first ``tare_samples`` forces of each source, which are
held back until then and emitted tared; on ``tare()`` from the last ``tare_samples`` forces already
seen (the bar is expected free when the operator asks), or from the next ones if none were seen yet.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Protocol

from stemflex.config.sources import (
    CalibrationSettings,
    CanSourceSettings,
    SerialSourceSettings,
)
from stemflex.drivers.calibration import ForceTare, PositionTracker
from stemflex.drivers.clock import ClockAlignment
from stemflex.drivers.decode_can import CanDecoder
from stemflex.drivers.decode_line import LineDecoder
from stemflex.drivers.reading import Reading
from stemflex.drivers.records import RawRecord, Rejection, Sample, Signal

# the signals as module constants: an enum member read off its class costs ~0.1 us on every record
_FORCE = Signal.FORCE
_POSITION = Signal.POSITION


class Decoder(Protocol):
    def decode(self, record: RawRecord) -> Reading | Rejection: ...


def make_decoder(settings: SerialSourceSettings | CanSourceSettings) -> Decoder:
    """The decoder for one source's settings."""
    if isinstance(settings, SerialSourceSettings):
        return LineDecoder(settings)
    return CanDecoder(settings)


def _signal_meta(settings: SerialSourceSettings | CanSourceSettings, role: str) -> tuple[str, float | None]:
    """(unit, wrap modulus in the field's unit or None) of the source's field with this role."""
    if isinstance(settings, SerialSourceSettings):
        for f in settings.protocol.fields.values():
            if f.role == role:
                return f.unit, None
        return "", None
    for fr in settings.frames:
        for s in fr.signals.values():
            if s.role == role:
                modulus = (2 ** (8 * s.length)) * abs(s.scale) * s.factor if s.wrap else None
                return s.unit, modulus
    if settings.dbc is not None:
        for f in settings.dbc.signals.values():
            if f.role == role:
                return f.unit, None
    return "", None


class _SourceState:
    """Calibration state of one source."""

    def __init__(self, settings: SerialSourceSettings | CanSourceSettings, cal: CalibrationSettings) -> None:
        self.decoder = make_decoder(settings)
        self.force_unit, _ = _signal_meta(settings, "force")
        pos_unit, pos_mod = _signal_meta(settings, "position")
        self.pos_per_mm = cal.counts_per_mm if pos_unit == "counts" else 1.0
        if pos_unit == "counts" and cal.wrap_counts is not None:
            pos_mod = float(cal.wrap_counts)
        self.force_per_unit = cal.load_cell_n_per_count if self.force_unit == "counts" else 1.0
        _, self.time_modulus = _signal_meta(settings, "device_time")
        self.position = PositionTracker(pos_mod / self.pos_per_mm if pos_mod else None, cal.max_step_mm)
        self.tare = ForceTare(cal.tare_samples, cal.tare_at_start)
        self.held: list[tuple[float, float, float | None]] = []  # forces awaiting the start tare
        self.clocks: dict[int, ClockAlignment] = {}  # one device clock per CAN id (0 for lines)
        self.time_last: dict[int, float] = {}
        self.time_turns: dict[int, int] = {}


class SignalChain:
    """Decoders + calibration + clock alignment for the configured sources (see module doc)."""

    def __init__(
        self,
        sources: Sequence[SerialSourceSettings | CanSourceSettings],
        calibration: CalibrationSettings | None = None,
    ) -> None:
        self.settings = calibration or CalibrationSettings()
        self._sources = {s.name: _SourceState(s, self.settings) for s in sources}
        if len(self._sources) != len(sources):
            raise ValueError("two sources with the same name")
        self._rejections: Counter[str] = Counter()
        self._samples: Counter[str] = Counter()

    # -- the stream -------------------------------------------------------------------------------

    def feed(self, source_name: str, record: RawRecord) -> list[Sample] | Rejection:
        """Decode and calibrate one record; its samples (and held-back forces it released) or why not."""
        state = self._sources.get(source_name)
        if state is None:
            return self._reject(Rejection("unknown_source", source_name))
        reading = state.decoder.decode(record)
        if isinstance(reading, Rejection):
            return self._reject(reading)
        if reading.force is None and reading.position is None:
            return self._reject(Rejection("no_signal", f"id {record.can_id:#x}"))
        host_s = record.host_mono_ns / 1e9
        t_s, device_t = host_s, reading.device_time_s
        if device_t is not None:
            device_t = self._unwrap_time(state, record.can_id, device_t)
            clock = state.clocks.get(record.can_id)
            if clock is None:
                clock = state.clocks[record.can_id] = ClockAlignment()
            t_s = clock.align(device_t, host_s)
        out: list[Sample] = []
        if reading.position is not None:
            mm = state.position.update(reading.position / state.pos_per_mm) * self.settings.direction
            out.append(Sample(_POSITION, mm, t_s, device_t))
            self._samples["position"] += 1
        if reading.force is not None:
            decoded = reading.force * state.force_per_unit
            holding = state.tare.pending and self.settings.tare_at_start and state.tare.applied == 0
            done = state.tare.observe(decoded)
            if holding:
                state.held.append((decoded, t_s, device_t))
                if done:
                    out.extend(self._force(state, v, t, d) for v, t, d in state.held)
                    state.held.clear()
            else:
                out.append(self._force(state, decoded, t_s, device_t))
        return out

    def tare(self) -> dict[str, object]:
        """Tare every load cell now, from its last ``tare_samples`` forces (from the next ones if none)."""
        result: dict[str, object] = {}
        for name, state in self._sources.items():
            if not state.force_unit:
                continue
            if state.tare.pending and state.tare.applied == 0 and self.settings.tare_at_start:
                result[name] = {"status": "pending", "samples": self.settings.tare_samples}
                continue
            applied = state.tare.request()
            result[name] = (
                {"status": "applied", "tare_n": state.tare.value, "samples": state.tare.used}
                if applied else {"status": "pending", "samples": self.settings.tare_samples}
            )
        return result

    # -- what to record ---------------------------------------------------------------------------

    def calibration(self) -> dict[str, object]:
        """Current calibration values (JSON-able), recorded in the log with the data."""
        c = self.settings
        sources: dict[str, object] = {}
        for name, st in self._sources.items():
            sources[name] = {
                "tare_n": st.tare.value,
                "tare_samples_used": st.tare.used,
                "tare_pending": st.tare.pending,
                "tares_applied": st.tare.applied,
                "encoder_resets": st.position.resets,
                "clocks": {f"{cid:#x}": clk.state() for cid, clk in st.clocks.items()},
            }
        return {
            "tare_at_start": c.tare_at_start,
            "tare_samples": c.tare_samples,
            "load_cell_n_per_count": c.load_cell_n_per_count,
            "force_gain": c.force_gain,
            "counts_per_mm": c.counts_per_mm,
            "direction": c.direction,
            "wrap_counts": c.wrap_counts,
            "max_step_mm": c.max_step_mm,
            "sources": sources,
        }

    def counters(self) -> dict[str, int]:
        """Rejected records by reason."""
        return dict(self._rejections)

    def sample_counts(self) -> dict[str, int]:
        """Samples emitted per signal ("force", "position")."""
        return dict(self._samples)

    # -- internals --------------------------------------------------------------------------------

    def _reject(self, rejection: Rejection) -> Rejection:
        self._rejections[rejection.reason] += 1
        return rejection

    def _force(self, state: _SourceState, decoded: float, t_s: float, device_t: float | None) -> Sample:
        self._samples["force"] += 1
        return Sample(_FORCE, (decoded - state.tare.value) * self.settings.force_gain, t_s, device_t)

    @staticmethod
    def _unwrap_time(state: _SourceState, key: int, device_t: float) -> float:
        """Undo the wrap-around of a device time counter (e.g. uint32 microseconds, 71.6 min)."""
        modulus = state.time_modulus
        if modulus is None:
            return device_t
        last = state.time_last.get(key)
        turns = state.time_turns.get(key, 0)
        if last is not None and device_t < last - modulus / 2:
            turns += 1
            state.time_turns[key] = turns
        state.time_last[key] = device_t
        return device_t + turns * modulus
