"""pyserial URL handler ``buffered://PATH``: a serial port that reads in bulk and serves small reads
from memory.

python-can's slcan backend reads the adapter one byte per ``read(1)``, each a system call; at 4000
frames/s that is ~90,000 calls a second. Behind this handler the same backend code runs unchanged
(``can.Bus(interface="slcan", channel="buffered:///dev/ttyACM0")``) while the port does one
``os.read`` per burst. Registered by importing this module (``stemflex.drivers.can_source`` does).
"""

from __future__ import annotations

import serial

PREFIX = "buffered://"


class BufferedSerial(serial.Serial):
    """A ``serial.Serial`` whose reads are served from a buffer filled by bulk reads.

    ``read(n)`` waits (up to the timeout) only when nothing is buffered or waiting; otherwise it
    returns what there is, up to n bytes, at once (python-can's slcan reads one byte at a time).
    """

    def __init__(self, *args: object, **kwargs: object) -> None:
        self._rbuf = b""
        self._rpos = 0
        super().__init__(*args, **kwargs)

    @property
    def in_waiting(self) -> int:
        buffered = len(self._rbuf) - self._rpos
        return buffered if buffered else super().in_waiting  # no system call while bytes are buffered

    def read(self, size: int = 1) -> bytes:
        pos, buf = self._rpos, self._rbuf
        if len(buf) - pos < size:
            rest = buf[pos:]
            waiting = super().in_waiting
            if not waiting and not rest:
                rest = super().read(1)  # nothing at all: wait up to the port's timeout
                waiting = super().in_waiting if rest else 0
            if waiting:
                rest += super().read(waiting)
            buf, pos = rest, 0
        out = buf[pos : pos + size]
        self._rbuf, self._rpos = buf, pos + len(out)
        return out

    def reset_input_buffer(self) -> None:
        self._rbuf, self._rpos = b"", 0
        super().reset_input_buffer()


def serial_class_for_url(url: str) -> tuple[str, type[serial.Serial]]:
    """pyserial's hook: the device path behind ``buffered://`` and the class that opens it."""
    if not url.lower().startswith(PREFIX):
        raise ValueError(f"not a {PREFIX} URL: {url!r}")
    return url[len(PREFIX) :], BufferedSerial


def register() -> None:
    """Make ``serial.serial_for_url`` know the ``buffered://`` scheme."""
    if "stemflex.drivers" not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append("stemflex.drivers")
