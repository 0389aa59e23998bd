"""The loads' correction ratios kept on disk, so that a season's geometries cost their reference runs once.

Why: a new row geometry with heads and friction costs seconds to minutes of reference runs
(`loads_exact`); the daemon restarts every day and a season is replayed many times. One JSON file
(`ratios_file()`, in the daemon's data folder or beside a replay's output) holds every ratio computed,
keyed by the rounded node key (`loads_exact.RatioKey`) and tagged with the reference's version
(`loads_exact.REFERENCE_VERSION`): ratios of another version are not used.

Written atomically (a temporary file, then a rename), merged with what the file holds when written,
so two writers never drop each other's ratios and a good file never shrinks. A file that cannot be
read (not JSON, a wrong layout, a ratio that is not a finite positive number) is refused whole: a
counted log line, the file moved aside (``.corrupt``) and not overwritten before that.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import math
import os
import threading
from pathlib import Path
from typing import Any

from stemflex.solver import loads_exact
from stemflex.solver.loads_exact import LoadedPeak, RatioKey

log = logging.getLogger(__name__)

_FORMAT = 1


def ratios_file() -> str:
    """The file's name: one per reference version, so another version's file is left as it is."""
    return f"loads_ratios-{loads_exact.REFERENCE_VERSION}.json"


def key_text(key: RatioKey) -> str:
    """The node key as text: floats by repr (exact round trip), fields joined by '|'."""
    h, s, t, w, q, mu, segments = key
    return "|".join((repr(h), repr(s), str(t), repr(w), repr(q), repr(mu), str(segments)))


def parse_key(text: str) -> RatioKey:
    """The node key of ``key_text``; ValueError if it is not one."""
    parts = text.split("|")
    if len(parts) != 7:
        raise ValueError(f"a ratio key has 7 fields, got {text!r}")
    h, s, w, q, mu = (float(parts[i]) for i in (0, 1, 3, 4, 5))
    t, segments = int(parts[2]), int(parts[6])
    if not all(math.isfinite(v) for v in (h, s, w, q, mu)) or t < 1 or segments < 1:
        raise ValueError(f"a ratio key out of range: {text!r}")
    return (h, s, t, w, q, mu, segments)


class RatioStore:
    """``RatioStore(folder)``: the ratios file in ``folder``; ``load()`` puts its ratios into
    `loads_exact`'s kept ones, ``add()`` + ``save()`` write new ones. ``refused`` counts the files
    refused as corrupt (each with a log line)."""

    def __init__(self, folder: Path) -> None:
        self.path = Path(folder) / ratios_file()
        self.refused = 0
        self.loaded = 0
        self._new: dict[RatioKey, LoadedPeak] = {}
        self._lock = threading.Lock()

    def read(self) -> dict[RatioKey, LoadedPeak]:
        """The file's ratios of this reference version ({} when there is no file); a corrupt file is
        refused (counted, logged, moved aside) and reads as {}."""
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return {}
        except OSError as exc:
            log.warning("loads' ratios file %s not read: %s", self.path, exc)
            return {}
        try:
            return _parse(json.loads(text))
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            self.refused += 1
            aside = self.path.with_name(self.path.name + ".corrupt")
            with contextlib.suppress(OSError):
                os.replace(self.path, aside)
            log.error("loads' ratios file %s refused as corrupt (%d refused so far): %s; moved to %s, "
                      "its ratios are computed again", self.path, self.refused, exc, aside.name)  # fmt: skip
            return {}

    def load(self) -> int:
        """Keep the file's ratios in this process (`loads_exact.keep`); how many."""
        got = self.read()
        for key, ratio in got.items():
            loads_exact.keep(key, ratio)
        self.loaded = len(got)
        if got:
            log.info("loads' correction: %d ratios read from %s", len(got), self.path)
        return len(got)

    def add(self, key: RatioKey, ratio: LoadedPeak) -> None:
        """A ratio to write at the next ``save``."""
        with self._lock:
            self._new[key] = ratio

    def add_kept(self) -> None:
        """Every ratio this process keeps, to write at the next ``save`` (a replay's, computed here)."""
        with self._lock:
            self._new.update(loads_exact.kept_items())

    def save(self) -> int:
        """Write the file: what it holds now plus the ratios added (atomic); how many it holds. Nothing
        is written when nothing was added. A file refused as corrupt is moved aside first (``read``).
        Writers of one folder (a replay's processes) take turns by a lock file."""
        with self._lock:
            if not self._new:
                return 0
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path.with_name(self.path.name + ".lock"), "a") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)
                return self._write()

    def _write(self) -> int:
        """The merge and the atomic write (the caller holds both locks)."""
        merged = {**self.read(), **self._new}
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        data = document(merged)
        with open(tmp, "w", encoding="utf-8") as out:
            out.write(json.dumps(data, indent=0) + "\n")
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, self.path)
        self._new.clear()
        return len(merged)


def read_ratios(path: Path) -> dict[RatioKey, LoadedPeak]:
    """The ratios of a file in this layout at any path (ValueError if it is not one): what the
    correction across geometries is fitted to (`loads_surrogate_fit`)."""
    return _parse(json.loads(Path(path).read_text(encoding="utf-8")))


def document(ratios: dict[RatioKey, LoadedPeak]) -> dict[str, Any]:
    """The JSON document of ``ratios`` in this layout (this reference version)."""
    return {
        "format": _FORMAT,
        "reference": loads_exact.REFERENCE_VERSION,
        "ratios": {key_text(k): [r.fx_ratio, r.f_ratio] for k, r in sorted(ratios.items())},
    }


def _parse(data: Any) -> dict[RatioKey, LoadedPeak]:
    """The ratios of a file's JSON; those of another reference version are skipped (logged)."""
    if not isinstance(data, dict) or data.get("format") != _FORMAT:
        raise ValueError(f"not a ratios file of format {_FORMAT}")
    ratios = data["ratios"]
    if not isinstance(ratios, dict):
        raise ValueError("'ratios' is not a mapping")
    if data.get("reference") != loads_exact.REFERENCE_VERSION:
        log.info("loads' ratios of reference %r skipped (this one is %r)", data.get("reference"),
                 loads_exact.REFERENCE_VERSION)  # fmt: skip
        return {}
    out: dict[RatioKey, LoadedPeak] = {}
    for text, pair in ratios.items():
        fx, f = (float(v) for v in pair)
        if not (math.isfinite(fx) and fx > 0.0 and math.isfinite(f) and f > 0.0) or len(pair) != 2:
            raise ValueError(f"ratio {text}: {pair!r} is not two finite numbers > 0")
        out[parse_key(text)] = LoadedPeak(fx, f)
    return out
