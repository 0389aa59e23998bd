"""What a replay over an archive reads: files, folders (searched recursively), glob patterns and
manifest files, expanded into one deterministic list of MCAP files.

Folders give their ``*.mcap`` files at any depth, sorted by path; a pattern (``data/2026-*/*.mcap``,
``**`` for any depth) its matches, sorted; a manifest holds one file, folder or pattern per line
(relative to the manifest's folder; blank lines and ``#`` comments skipped), in its order. A file
named twice is read once (where it first appears). The order is the order of the rows in the CSV.
"""

from __future__ import annotations

import glob
from collections.abc import Iterable
from pathlib import Path

from stemflex.config.errors import StemflexError

_PATTERN_CHARS = "*?["


class ArchiveError(StemflexError, ValueError):
    """An input that names nothing: a missing file, an empty folder or pattern, an unreadable manifest."""


def _expand_one(item: str, base: Path | None = None) -> list[Path]:
    path = Path(item)
    if base is not None and not path.is_absolute():
        path = base / path
    if any(c in item for c in _PATTERN_CHARS):
        found = sorted(Path(p) for p in glob.glob(str(path), recursive=True) if Path(p).is_file())
        if not found:
            raise ArchiveError(f"no file matches {item}")
        return found
    if path.is_dir():
        found = sorted(p for p in path.rglob("*.mcap") if p.is_file())
        if not found:
            raise ArchiveError(f"no .mcap file in the folder {path}")
        return found
    if not path.is_file():
        raise ArchiveError(f"no such file: {path}")
    return [path]


def read_manifest(manifest: Path) -> list[Path]:
    """The files a manifest names (see module doc)."""
    try:
        lines = manifest.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ArchiveError(f"cannot read the manifest {manifest}: {exc}") from None
    out: list[Path] = []
    for number, line in enumerate(lines, 1):
        entry = line.split("#", 1)[0].strip()
        if not entry:
            continue
        try:
            out += _expand_one(entry, manifest.parent)
        except ArchiveError as exc:
            raise ArchiveError(f"{manifest}:{number}: {exc}") from None
    return out


def expand_inputs(items: Iterable[str | Path], manifests: Iterable[Path] = ()) -> list[Path]:
    """Every MCAP file the inputs name, in order, each once."""
    found: list[Path] = []
    for item in items:
        found += _expand_one(str(item))
    for manifest in manifests:
        found += read_manifest(Path(manifest))
    seen: set[Path] = set()
    out = []
    for p in found:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out
