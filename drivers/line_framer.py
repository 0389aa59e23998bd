"""Cutting a serial byte stream into line records, losing nothing.

Lines end at the terminator (stripped). A line whose start was not seen (the first one after
opening, or the rest of a line cut by a timeout) is flagged ``LINE_PARTIAL``; a line longer than
``max_line_bytes`` is cut into pieces flagged ``LINE_OVERLONG``. Joining the records' data with the
terminators gives back exactly the bytes received.
"""

from __future__ import annotations

from stemflex.drivers.records import RawRecord, RecordFlags, RecordKind


def _record(mono_ns: int, wall_ns: int, data: bytes, flags: RecordFlags) -> RawRecord:
    return RawRecord(RecordKind.SERIAL_LINE, mono_ns, wall_ns, data, flags=flags)


class LineFramer:
    """Stateful splitter of one serial stream into ``RawRecord`` lines."""

    def __init__(self, terminator: str = "\r\n", max_line_bytes: int = 256) -> None:
        self._sep = terminator[-1].encode()[0]
        self._strip_cr = terminator == "\r\n"
        self.max_line_bytes = max_line_bytes
        self._buf = bytearray()
        self.first_line = True  # the next line's start may not have been seen
        self._continuation = False  # the buffer continues a line cut as over-long
        self.since_ns = 0  # host time the buffered bytes started arriving

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def restart(self) -> None:
        """A new connection: forget buffered bytes; the next line may start mid-way."""
        self._buf.clear()
        self.first_line = True
        self._continuation = False

    def feed(self, chunk: bytes, mono_ns: int, wall_ns: int) -> list[RawRecord]:
        """Add received bytes; the records of the lines they complete."""
        if not chunk:
            return []
        if not self._buf:
            self.since_ns = mono_ns
        self._buf += chunk
        out: list[RawRecord] = []
        buf, limit, start = self._buf, self.max_line_bytes, 0
        while True:
            end = buf.find(self._sep, start)
            if end < 0:
                break
            if end - start > limit:
                out.append(self._piece(buf[start : start + limit], mono_ns, wall_ns))
                start += limit
                continue
            line_end = end - 1 if self._strip_cr and end > start and buf[end - 1] == 0x0D else end
            flags = RecordFlags.NONE
            if self._continuation:
                flags = RecordFlags.LINE_OVERLONG
            elif self.first_line:
                flags = RecordFlags.LINE_PARTIAL
            self._continuation = False
            self.first_line = False
            out.append(_record(mono_ns, wall_ns, bytes(buf[start:line_end]), flags))
            start = end + 1
        while len(buf) - start > limit:
            out.append(self._piece(buf[start : start + limit], mono_ns, wall_ns))
            start += limit
        if start:
            del buf[:start]
            self.since_ns = mono_ns
        return out

    def cut(self, mono_ns: int, wall_ns: int) -> RawRecord | None:
        """End the buffered bytes as a record without terminator (timeout, loss); None if empty."""
        if not self._buf:
            return None
        flags = RecordFlags.LINE_PARTIAL | (RecordFlags.LINE_OVERLONG if self._continuation else 0)
        rec = _record(mono_ns, wall_ns, bytes(self._buf), RecordFlags(flags))
        self._buf.clear()
        self.first_line = True  # what follows may be the rest of the line that was cut
        self._continuation = False
        return rec

    def _piece(self, data: bytearray, mono_ns: int, wall_ns: int) -> RawRecord:
        self._continuation = True
        self.first_line = False
        return _record(mono_ns, wall_ns, bytes(data), RecordFlags.LINE_OVERLONG)
