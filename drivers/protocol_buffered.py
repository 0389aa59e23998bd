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
    """A ``serial.Serial`` whose reads are served from a buffer filled by bulk reads."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self._rbuf = bytearray()
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    @property
    def in_waiting(self) -> int:
        return len(self._rbuf) + super().in_waiting

    def read(self, size: int = 1) -> bytes:
        if len(self._rbuf) < size:
            waiting = super().in_waiting
            if not waiting and not self._rbuf:
                self._rbuf += super().read(1)  # nothing at all: wait up to the port's timeout
                waiting = super().in_waiting if self._rbuf else 0
            if waiting:
                self._rbuf += super().read(waiting)
        out = bytes(self._rbuf[:size])
        del self._rbuf[:size]
        return out

    def reset_input_buffer(self) -> None:
        self._rbuf.clear()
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
