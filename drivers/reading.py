"""What a decoder makes of records: values in the fields' units, before calibration."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from stemflex.drivers.records import RawRecord, Rejection

if TYPE_CHECKING:
    from stemflex.drivers.record_batch import RecordBatch


class Reading(NamedTuple):
    """Decoded values of one record (N, mm, s; or counts for a field in counts). None: not in it.

    Immutable like the samples made from it; a named tuple because one is made per record and
    costs half of a frozen dataclass to build.
    """

    force: float | None = None
    position: float | None = None
    device_time_s: float | None = None


# a role's column in Readings.values (and its field's position in a Reading)
SLOTS = {"force": 0, "position": 1, "device_time": 2}


class Readings:
    """Decoded values of a set of records, in columns (the batch form of :class:`Reading`).

    ``values[:, k]`` holds force (k = 0), position (1) and device time (2) in the fields' units;
    ``present[:, k]`` says which are in the record. ``rejected`` maps a row to why it was refused
    (its values are then absent).
    """

    __slots__ = ("present", "rejected", "values")

    def __init__(self, n: int) -> None:
        self.values = np.zeros((n, 3))
        self.present = np.zeros((n, 3), bool)
        self.rejected: dict[int, Rejection] = {}

    def __len__(self) -> int:
        return int(self.values.shape[0])

    def set(self, row: int, item: Reading | Rejection) -> None:
        """Row ``row`` from one record's decoder result."""
        if isinstance(item, Rejection):
            self.rejected[row] = item
            return
        for k, v in enumerate(item):
            if v is not None:
                self.values[row, k] = v
                self.present[row, k] = True

    def put(self, rows: Sequence[int] | np.ndarray, part: Readings) -> None:
        """The readings of some of the rows, ``part[k]`` being row ``rows[k]``."""
        rows = np.asarray(rows, np.intp)
        self.values[rows], self.present[rows] = part.values, part.present
        self.rejected.update({int(rows[k]): why for k, why in part.rejected.items()})

    def item(self, row: int) -> Reading | Rejection:
        """Row ``row`` as one record's decoder result."""
        if row in self.rejected:
            return self.rejected[row]
        vals = [float(v) if p else None for v, p in zip(self.values[row], self.present[row], strict=True)]
        return Reading(*vals)


def decode_each(
    decode: Callable[[RawRecord], Reading | Rejection], batch: RecordBatch, rows: np.ndarray
) -> Readings:
    """``Readings`` of ``rows`` of a batch by a decoder that takes one record at a time."""
    out = Readings(len(rows))
    for k, i in enumerate(rows.tolist()):
        out.set(k, decode(batch.record(i)))
    return out
