"""The daemon's MCAP writer: raw records first, then every output, crash-safe and disk-aware.

Crash safety: a background thread closes the open chunk and fsyncs the file at least every
``flush_interval_s`` (it runs at half that period), so a power cut loses at most that much; a file
left without a footer is repaired by ``recovery.repair_in_place``. Rotation by size and age, decided before a
message is written (an idle recording rotates with its next message); each file is
self-describing (header, schemas, channels and every metadata record repeated). A disk that runs
low (free space under ``min_free_bytes``) or any write error stops writing cleanly: the file is
finished, ``healthy`` turns False, ``stop_reason`` says why, and no exception reaches the caller.

Writing resumes by itself: every ``resume_interval_s`` a stopped writer tries to start a new file
(with the disk's reserve plus what it holds free again). Until then the inputs (raw records,
``/control``, ``/gap``) are held in memory up to ``outage_buffer_bytes`` (outputs, which replay
recomputes from the inputs, up to half of it), in order, and written first when it resumes; the
messages of a chunk that never reached the file are held the same way. Raw records past the bound
are lost: counted (``lost_raw``) and written as one ``/gap`` per source (reason
``recording_outage``) on resume. Other messages not kept are counted in ``dropped``. An open that
fails for want of a file descriptor (EMFILE) takes the process's descriptor reserve
(``descriptors``).
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import platform
import socket
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any, cast

from mcap.writer import CompressionType, Writer
from stemflex.config.recording import RecordingSettings
from stemflex.daemon.log import descriptors
from stemflex.daemon.log import topics as topics
from stemflex.daemon.log.scan import MESSAGE_HEADER_BYTES
from stemflex.daemon.log.topics import JsonTopic
from stemflex.daemon.version import software_version
from stemflex.drivers.acquisition import Gap
from stemflex.drivers.records import RawRecord

log = logging.getLogger(__name__)

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
OUTAGE_GAP_REASON = "recording_outage"  # the /gap reason of raw records lost while writing was stopped
RESUME_MARGIN_BYTES = 1024 * 1024  # free space asked above the reserve (and what is held) to resume
LOST_SPANS_KEPT = 1000  # past outages remembered for ``lost_between``


# a message as ``_add`` takes it: (key, log_time_ns, data, publish_time_ns, raw); key: the source
# of a raw record, the topic's name of a JSON message. Plain values only: the garbage collector
# leaves such tuples alone (a kept callable would make it walk every one of a chunk's messages)
_Entry = tuple[str, int, bytes, int, bool]


@dataclass
class _Message:
    """A message not (yet) in a file: what ``_add`` needs to write it later."""

    key: str
    log_time_ns: int
    data: bytes
    publish_time_ns: int
    raw: bool
    size: int

    @classmethod
    def of(cls, entry: _Entry) -> _Message:
        return cls(*entry, len(entry[2]) + MESSAGE_HEADER_BYTES)

    def entry(self) -> _Entry:
        return (self.key, self.log_time_ns, self.data, self.publish_time_ns, self.raw)


@dataclass
class LostSpan:
    """Raw records of one source not kept while writing was stopped (host clocks, ns)."""

    source: str
    first_mono_ns: int
    last_mono_ns: int
    first_wall_ns: int
    last_wall_ns: int
    count: int = 1


_CHUNK_OPCODE = 0x06


class _CountedFile:
    """The file as the mcap Writer sees it, counting the bytes it writes: the file's size is known
    without a system call, and a chunk closed by the Writer shows as bytes written. The file is
    unbuffered (the Writer hands it whole records, a chunk at a time), so ``chunks`` counts the
    chunk records that reached the OS: after a failed write, the messages of a chunk that got
    there are known to be in the file, those of one that did not are known not to be. A record
    torn by a failed write is cut off again (the file starts empty, so ``written`` is where it
    began): a torn uncompressed chunk still frames messages a scan reads, and they are held for
    the next file, so left in this one they would be in two."""

    def __init__(self, fh: Any) -> None:
        self.fh = fh
        self.written = 0
        self.chunks = 0

    def write(self, data: Any) -> int:
        view = memoryview(data).cast("B")
        done = 0
        try:
            while done < len(view):  # a raw file may write less than asked (a disk running full)
                done += self.fh.write(view[done:])
        except OSError:
            if done:
                self._cut_torn_record()
            raise
        self.written += len(view)
        if len(view) and view[0] == _CHUNK_OPCODE:
            self.chunks += 1
        return done

    def _cut_torn_record(self) -> None:
        """Back to the end of the last whole record (shrinking a file always finds room)."""
        try:
            os.ftruncate(self.fh.fileno(), self.written)
            self.fh.seek(self.written)
        except OSError as exc:
            log.error("could not cut a torn record off the end of the file: %s", exc)

    def tell(self) -> int:
        return self.fh.tell()

    def flush(self) -> None:
        self.fh.flush()

    def fileno(self) -> int:
        return self.fh.fileno()

    def close(self) -> None:
        self.fh.close()


def software_metadata() -> dict[str, str]:
    """The ``software`` metadata record: version, host, python."""
    return {"version": software_version(), "host": socket.gethostname(), "python": platform.python_version()}


class LogWriter:
    """Writes one recording as a sequence of MCAP files in ``data_dir``.

    Thread-safe: the acquisition loop, the pipeline's sink and the flusher thread share it.
    ``metadata`` maps record names (``settings``, ``software``, ...) to string dicts; it is written
    at the start of every file, with a ``clock`` record (wall - monotonic offset, file index).
    """

    def __init__(
        self,
        settings: RecordingSettings,
        data_dir: Path,
        metadata: dict[str, dict[str, str]],
        *,
        flusher: bool = True,
    ) -> None:
        self.settings = settings
        self.data_dir = Path(data_dir)
        self._metadata = {name: dict(values) for name, values in metadata.items()}
        self._lock = threading.Lock()
        self._writer: Writer | None = None
        self._fh: Any = None
        self._out = _CountedFile(None)
        self._path: Path | None = None
        self._files: list[Path] = []
        self._healthy = True
        self._stop_reason: str | None = None
        self._channels: dict[str, int] = {}  # topic -> channel id in the current file
        self._json_topics: dict[str, JsonTopic] = {topics.GAP.name: topics.GAP}  # by name, as used
        self._channel_table: dict[str, str] = {}  # channel id -> its definition (METADATA_CHANNELS)
        self._file_opened_mono = 0.0
        self._pending_bytes = 0  # uncompressed bytes added since the last flush
        self._file_bytes = 0  # bytes in the file at the last flush or chunk close
        self._dirty = False  # something written since the last fsync
        self._sequence = 0
        self.messages = 0  # messages written over all files
        self.dropped = 0  # messages not written because writing stopped
        self.encode_errors = 0  # messages whose content could not be encoded (caller's bug)
        self.lost_raw = 0  # raw records not kept while writing was stopped (written as /gap)
        self.outages = 0  # how often writing stopped
        self.held_peak_bytes = 0  # most bytes held at once while stopped
        self._held: deque[_Message] = deque()  # in order, waiting for the next file
        self._held_bytes = 0
        self._held_full = False  # the bound was reached: nothing more is held until resume
        self._since_flush: list[_Entry] = []  # written since the file last reached the OS
        self._lost: dict[str, LostSpan] = {}  # this outage's lost raw records, per source
        self._lost_spans: deque[LostSpan] = deque(maxlen=LOST_SPANS_KEPT)
        self._stopped_mono: float | None = None
        self.resume_problem: str | None = None  # why the last attempt to resume failed
        self._next_resume_mono = 0.0
        if settings.descriptor_reserve:
            descriptors.install(settings.descriptor_reserve)
        self.last_flush_mono = time.monotonic()
        self._closed = False
        self._statvfs_warned = False
        self._stop_event = threading.Event()
        # read once: a rotation must not need a descriptor for the package's metadata (EMFILE)
        try:
            self._library = f"stemflex {software_version()}"
        except OSError:  # no descriptor even for that: the software metadata record says it
            self._library = "stemflex"
        with self._lock:
            try:
                self.data_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                self._fail(f"cannot create data folder {self.data_dir}: {exc}")
            else:
                self._open_file()
        self._thread: threading.Thread | None = None
        if flusher:  # also while stopped: it is what resumes the recording
            self._thread = threading.Thread(target=self._flush_loop, name="mcap-flush", daemon=True)
            self._thread.start()

    # ----- public state
    @property
    def current_path(self) -> Path | None:
        """The file being written, None once writing stopped."""
        return self._path

    @property
    def files(self) -> list[Path]:
        """Every file this writer started, in order."""
        return list(self._files)

    @property
    def healthy(self) -> bool:
        return self._healthy

    @property
    def stop_reason(self) -> str | None:
        """Why writing stopped (disk full, write error), None while healthy or after a normal close."""
        return self._stop_reason

    def free_bytes(self) -> int:
        """Free bytes on the data folder's file system (for an unprivileged user)."""
        st = os.statvfs(self.data_dir)
        return st.f_bavail * st.f_frsize

    def stats(self) -> dict[str, Any]:
        """For `stemflex status`: file, counts, disk left."""
        try:
            free: int | None = self.free_bytes()
        except OSError:
            free = None
        return {
            "file": str(self._path) if self._path else None,
            "files": len(self._files),
            "messages": self.messages,
            "dropped": self.dropped,
            "healthy": self._healthy,
            "stop_reason": self._stop_reason,
            "free_bytes": free,
            "outages": self.outages,
            "held_bytes": self._held_bytes,
            "lost_raw": self.lost_raw,
        }

    def outage_stats(self) -> dict[str, Any]:
        """For `stemflex status`: outages so far, what is held now, what was lost, the last
        failed attempt to resume."""
        return {
            "outages": self.outages,
            "held_bytes": self._held_bytes,
            "lost_raw": self.lost_raw,
            "dropped": self.dropped,
            "resume_problem": self.resume_problem if not self._healthy else None,
        }

    @property
    def held_bytes(self) -> int:
        """Bytes of messages held in memory while writing is stopped."""
        return self._held_bytes

    def lost_between(self, start_wall_ns: int, end_wall_ns: int) -> int:
        """Raw records lost (not in any file) with a host wall time in [start, end] of a plot, at
        most: a span counts whole when it overlaps."""
        with self._lock:
            spans = [*self._lost_spans, *self._lost.values()]
        return sum(
            s.count for s in spans if s.first_wall_ns <= end_wall_ns and s.last_wall_ns >= start_wall_ns
        )

    # ----- writing (hot path)
    def write_raw(self, source_name: str, record: RawRecord) -> None:
        """Store one raw record on ``/raw/<source>`` (log time = its host monotonic ns)."""
        self._add(
            source_name,
            record.host_mono_ns,
            record.encode(),
            record.host_wall_ns,
            raw=True,
        )

    def write_raw_batch(self, source_name: str, records: Sequence[RawRecord]) -> None:
        """Store raw records of one source on ``/raw/<source>``, in order, under one lock: what
        ``write_raw`` does for each (the live path's cost per record)."""
        add = self._add_locked
        with self._lock:
            for r in records:
                add((source_name, r.host_mono_ns, r.encode(), r.host_wall_ns, True))

    def write_json(self, topic: JsonTopic, message: dict[str, Any], log_time_ns: int) -> None:
        """Store one JSON message (compact encoding, NaN as null) on ``topic``."""
        try:
            data = topics.encode_json(message)
        except (TypeError, ValueError) as exc:
            self.encode_errors += 1
            log.error("not logged: message on %s cannot be encoded as JSON: %s", topic.name, exc)
            return
        if topic.name not in self._json_topics:
            self._json_topics[topic.name] = topic
        self._add(topic.name, log_time_ns, data, log_time_ns)

    def _add(
        self,
        key: str,
        log_time_ns: int,
        data: bytes,
        publish_time_ns: int,
        *,
        raw: bool = False,
    ) -> None:
        """One message into the open file: rotate first when due; held (or counted) while writing
        is stopped; a write error stops writing cleanly instead of raising. (The hot path: no
        object per message but the tuple kept until its chunk reaches the file.)"""
        with self._lock:
            self._add_locked((key, log_time_ns, data, publish_time_ns, raw))

    def _add_locked(self, entry: _Entry) -> None:
        """``_add`` with the lock held."""
        if self._writer is None and not self._closed and time.monotonic() >= self._next_resume_mono:
            self._try_resume()
        if self._writer is not None and self._due_for_rotation():
            self._rotate()
        if self._writer is None or self._held:
            self._hold(_Message.of(entry))
            return
        self._write_one(entry)

    def _write_one(self, entry: _Entry) -> bool:
        """Write one message into the open file (lock held); on a write error the message and the
        rest of its chunk are held and writing stops. True when written."""
        assert self._writer is not None
        out = self._out
        before, chunks = out.written, out.chunks
        self._since_flush.append(entry)
        key, log_time_ns, data, publish_time_ns, raw = entry
        try:
            channel = self._channels.get(key)
            if channel is None:
                channel = self._raw_channel(key) if raw else self._json_channel(self._json_topics[key])
            self._writer.add_message(channel, log_time_ns, data, publish_time_ns)
        except OSError as exc:
            self.messages += 1  # counted with the others of its chunk: in the file, or held back
            self._chunk_landed(chunks)
            self._fail(f"write error: {exc}", broken=True)
            return False
        if out.chunks != chunks:  # a chunk closed with this message in it: all in the file
            self._since_flush.clear()
        self._added(len(data), out.written != before)
        return True

    def _hold(self, message: _Message) -> None:
        """Keep a message for the next file while writing is stopped, within the bound: inputs up
        to ``outage_buffer_bytes``, outputs up to half of it; a raw record past it is lost (and
        becomes a gap), any other message is counted as dropped."""
        if self._closed:
            self.dropped += 1
            return
        limit = self.settings.outage_buffer_bytes
        is_input = message.raw or message.key in topics.INPUT_TOPICS
        room = limit if is_input else limit // 2
        if not self._held_full and self._held_bytes + message.size <= room:
            self._held.append(message)
            self._held_bytes += message.size
            self.held_peak_bytes = max(self.held_peak_bytes, self._held_bytes)
            return
        if is_input and not self._held_full:
            self._held_full = True
            log.error(
                "MCAP recording still stopped with %d bytes held: inputs from now on are lost "
                "(counted, written as gaps when recording resumes)",
                self._held_bytes,
            )
        if message.raw:
            self._lose(message)
        else:
            self.dropped += 1

    def _lose(self, message: _Message) -> None:
        self.lost_raw += 1
        span = self._lost.get(message.key)
        mono, wall = message.log_time_ns, message.publish_time_ns
        if span is None:
            self._lost[message.key] = LostSpan(message.key, mono, mono, wall, wall)
        else:
            span.last_mono_ns, span.last_wall_ns = max(span.last_mono_ns, mono), max(span.last_wall_ns, wall)
            span.count += 1

    def set_metadata(self, name: str, values: dict[str, str]) -> None:
        """Add or replace a metadata record (e.g. calibration after a tare): written now and in every
        later file."""
        self._metadata[name] = dict(values)
        with self._lock:
            if self._writer is not None:
                try:
                    self._writer.add_metadata(name, dict(values))
                except OSError as exc:
                    self._fail(f"write error: {exc}", broken=True)

    def flush(self) -> None:
        """Close the open chunk and fsync now (also done by the flusher thread)."""
        fd = self._flush_locked()
        if fd is not None:
            self._fsync_dup(fd)

    def close(self) -> None:
        """Finish the current file (footer, summary, fsync). Idempotent. A writer stopped at this
        point makes one last attempt to resume, so what it holds reaches a file if it can."""
        self._stop_event.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        with self._lock:
            if self._writer is None and not self._closed and (self._held or self._lost):
                self._try_resume()
            self._closed = True
            self._finish_file()
            if self._held or self._lost:
                self.dropped += len(self._held)
                log.error(
                    "MCAP recording ended stopped: %d held messages and %d raw records not written",
                    len(self._held),
                    self.lost_raw,
                )
                self._held.clear()
                self._held_bytes = 0

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def log_handler(self, level: int = logging.INFO) -> logging.Handler:
        """A logging handler that writes records to ``/log`` (foxglove.Log)."""
        return _McapLogHandler(self, level)

    # ----- internals (called with the lock held)
    def _added(self, nbytes: int, chunk_closed: bool) -> None:
        self.messages += 1
        self._dirty = True
        if chunk_closed:  # the mcap Writer closed the chunk (with this message in it)
            self._file_bytes = self._out.written
            self._pending_bytes = 0
        else:  # still in the open chunk: its size, uncompressed
            self._pending_bytes += nbytes + MESSAGE_HEADER_BYTES

    def _due_for_rotation(self) -> bool:
        """Checked *before* each message, so a message and whatever the pipeline makes of it land in
        the same file (that keeps plots.csv's ``mcap_file`` reproducible by replay)."""
        return (
            self._file_bytes + self._pending_bytes >= self.settings.rotate_bytes
            or time.monotonic() - self._file_opened_mono >= self.settings.rotate_s
        )

    def _rotate(self) -> None:
        self._finish_file()
        self._open_file()

    def _raw_channel(self, source_name: str) -> int:
        assert self._writer is not None
        topic = topics.raw_topic(source_name)
        channel = self._writer.register_channel(
            topic, topics.RAW_ENCODING, 0, {"layout": topics.RAW_LAYOUT, "source": source_name}
        )
        self._channels[source_name] = channel
        self._note_channel(channel, topic, topics.RAW_ENCODING, "", "", b"")
        return channel

    def _json_channel(self, topic: JsonTopic) -> int:
        assert self._writer is not None
        schema_bytes = topic.schema_bytes()
        schema = self._writer.register_schema(topic.schema_name, topics.SCHEMA_ENCODING, schema_bytes)
        channel = self._writer.register_channel(topic.name, topics.JSON_ENCODING, schema)
        self._channels[topic.name] = channel
        self._note_channel(
            channel, topic.name, topics.JSON_ENCODING, topic.schema_name, topics.SCHEMA_ENCODING, schema_bytes
        )
        return channel

    def _note_channel(
        self, channel: int, topic: str, encoding: str, schema_name: str, schema_encoding: str, schema: bytes
    ) -> None:
        """The channel table as a metadata record outside the chunks, so a reader can still name the
        messages of later chunks when the chunk holding a channel's definition is lost."""
        assert self._writer is not None
        self._channel_table[str(channel)] = topics.encode_channel_entry(
            topic, encoding, schema_name, schema_encoding, schema
        )
        self._writer.add_metadata(topics.METADATA_CHANNELS, dict(self._channel_table))

    def _new_path(self) -> Path:
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        path = self.data_dir / f"{self.settings.file_prefix}-{stamp}-{self._sequence:03d}.mcap"
        n = 1
        while path.exists():
            path = self.data_dir / f"{self.settings.file_prefix}-{stamp}-{self._sequence:03d}-{n}.mcap"
            n += 1
        return path

    def _disk_low(self, extra_free_bytes: int = 0) -> str | None:
        try:
            free = self.free_bytes()
        except OSError as exc:  # a file system without statvfs: keep recording, say so once
            if not self._statvfs_warned:
                self._statvfs_warned = True
                log.warning("cannot read the free space of %s (%s): no disk-full check", self.data_dir, exc)
            return None
        needed = self.settings.min_free_bytes + extra_free_bytes
        if free < needed:
            return f"disk full: {free} bytes free on {self.data_dir} < minimum {needed}"
        return None

    def _open_file(self, extra_free_bytes: int = 0) -> None:
        reason = self._disk_low(extra_free_bytes)
        if reason is not None:
            self._fail(reason)
            return
        path = self._new_path()
        fh = None
        try:
            fh = descriptors.retry_on_emfile(
                lambda: open(path, "xb", buffering=0)  # noqa: SIM115 (lives as long as the file)
            )
            # advisory lock while writing: `stemflex recover` refuses a file that is still being written
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            out = _CountedFile(fh)
            writer = Writer(
                cast(IO[bytes], out),  # what the Writer uses of a file: write, tell, flush
                chunk_size=self.settings.chunk_bytes,
                compression=_COMPRESSION[self.settings.compression],
            )
            writer.start(profile=topics.PROFILE, library=self._library)
            for name, values in self._metadata.items():
                writer.add_metadata(name, values)
            wall, mono = time.time_ns(), time.monotonic_ns()
            writer.add_metadata(
                topics.METADATA_CLOCK,
                {
                    "wall_minus_mono_ns": str(wall - mono),
                    "started_wall_ns": str(wall),
                    "file_index": str(self._sequence),
                    "file_name": path.name,
                    "previous_file": self._files[-1].name if self._files else "",
                },
            )
            fh.flush()
            os.fsync(fh.fileno())
        except OSError as exc:
            if fh is not None:  # a file that holds only its header: not left behind
                with contextlib.suppress(OSError):
                    fh.close()
                with contextlib.suppress(OSError):
                    path.unlink()
            self._fail(f"cannot start {path}: {exc}")
            return
        self._fh, self._out, self._writer, self._path = fh, out, writer, path
        self._files.append(path)
        self._channels = {}
        self._channel_table = {}
        self._sequence += 1
        self._file_opened_mono = time.monotonic()
        self._pending_bytes = 0
        self._file_bytes = out.written
        log.info("recording to %s", path)

    def _finish_file(self, broken: bool = False) -> None:
        """Footer, summary, fsync. ``broken`` (a write to it failed): nothing more is written to it
        and its unbuffered rest is dropped, so the messages held for the next file are in no file
        yet (``stemflex recover`` finishes it, as after a crash)."""
        writer, fh, path = self._writer, self._fh, self._path
        self._writer, self._fh, self._path = None, None, None
        if writer is None:
            return
        if not broken:
            chunks = self._out.chunks
            try:
                writer.flush()  # the last chunk first: a failure after it costs only the summary
                self._since_flush.clear()
            except OSError as exc:
                self._chunk_landed(chunks)
                broken = True
                log.error("could not write the last chunk of %s (its messages are held): %s", path, exc)
        if broken:
            self._hold_unflushed()
            with contextlib.suppress(OSError):
                fh.close()
            log.error("left %s unfinished (recover it with `stemflex recover`)", path)
            return
        try:
            writer.finish()
            fh.flush()
            os.fsync(fh.fileno())
        except OSError as exc:
            log.error("could not finish %s (recover it with `stemflex recover`): %s", path, exc)
        finally:
            with contextlib.suppress(OSError):
                fh.close()

    def _fail(self, reason: str, *, broken: bool = False) -> None:
        """Stop writing: finish the file as far as possible, hold what did not reach it, say why.
        Resuming is tried every ``resume_interval_s`` (``_try_resume``)."""
        self._next_resume_mono = time.monotonic() + self.settings.resume_interval_s
        self.resume_problem = reason
        if self._healthy:  # else a failed attempt to resume: still stopped (the first reason kept)
            self._stop_reason = reason
            self._healthy = False
            self.outages += 1
            self._stopped_mono = time.monotonic()
            log.error("MCAP recording stopped: %s (resuming by itself once it can)", reason)
        self._finish_file(broken)

    def _chunk_landed(self, chunks_before: int) -> None:
        """After a failed write: a chunk record that reached the file since ``chunks_before`` holds
        every message written since the last one (the failure came after it, in its index)."""
        if self._out.chunks != chunks_before:
            self._since_flush.clear()

    def _hold_unflushed(self) -> None:
        """The messages written since the file last reached the OS go back to the front of the
        held queue (the chunk that held them never made it to the file)."""
        if not self._since_flush:
            return
        unflushed, self._since_flush = self._since_flush, []
        self.messages -= len(unflushed)
        for entry in reversed(unflushed):
            message = _Message.of(entry)
            self._held.appendleft(message)
            self._held_bytes += message.size
        self.held_peak_bytes = max(self.held_peak_bytes, self._held_bytes)

    def _try_resume(self) -> None:
        """Start a new file, write what was held and the gaps of what was lost (lock held). On
        failure the writer stays stopped until the next attempt."""
        self._next_resume_mono = time.monotonic() + self.settings.resume_interval_s
        descriptors.refill()
        if self._writer is None:
            try:
                self.data_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                self._fail(f"cannot create data folder {self.data_dir}: {exc}")
                return
            self._open_file(extra_free_bytes=self._held_bytes + RESUME_MARGIN_BYTES)
        if self._writer is None:
            return
        held = len(self._held)
        while self._held:
            message = self._held.popleft()
            self._held_bytes -= message.size
            if not self._write_one(message.entry()):  # stopped again: held once more (in front)
                return
        for span in self._lost.values():
            detail = f"{span.count} raw records not kept while recording was stopped"
            gap = Gap(span.source, span.first_mono_ns, span.last_mono_ns, OUTAGE_GAP_REASON, detail)
            data = topics.encode_json(gap.to_json())
            message = _Message(
                topics.GAP.name, span.last_mono_ns, data,
                span.last_mono_ns, False, len(data) + MESSAGE_HEADER_BYTES,
            )  # fmt: skip
            if not self._write_one(message.entry()):
                return
        lost = sum(span.count for span in self._lost.values())
        self._lost_spans.extend(self._lost.values())
        self._lost = {}
        self._held_full = False
        self._held_bytes = 0
        stopped_s = time.monotonic() - (self._stopped_mono or time.monotonic())
        self._healthy, self._stop_reason, self.resume_problem = True, None, None
        log.warning(
            "MCAP recording resumed after %.1f s: %d held messages written, %d raw records lost "
            "(written as gaps)",
            stopped_s,
            held,
            lost,
        )

    def _flush_locked(self) -> int | None:
        """Close the chunk, push it to the OS; return a dup of the fd to fsync outside the lock."""
        with self._lock:
            self.last_flush_mono = time.monotonic()
            if self._writer is None:
                return None
            reason = self._disk_low()
            if reason is not None:
                self._fail(reason)
                return None
            if not self._dirty:
                return None
            chunks = self._out.chunks
            try:
                self._writer.flush()
            except OSError as exc:
                self._chunk_landed(chunks)
                self._fail(f"write error: {exc}", broken=True)
                return None
            self._since_flush.clear()
            try:
                fd = os.dup(self._fh.fileno())
            except OSError as exc:  # no descriptor left for the dup (EMFILE): fsync under the lock
                fd = None
                try:
                    os.fsync(self._fh.fileno())
                except OSError as sync_exc:
                    self._fail(f"fsync failed: {sync_exc} (after {exc})")
                    return None
            self._dirty = False
            self._pending_bytes = 0
            self._file_bytes = self._out.written
            return fd

    def _fsync_dup(self, fd: int) -> None:
        try:
            os.fsync(fd)
        except OSError as exc:
            with self._lock:
                self._fail(f"fsync failed: {exc}")
        finally:
            os.close(fd)

    def _flush_loop(self) -> None:
        period = self.settings.flush_interval_s / 2
        while not self._stop_event.wait(period):
            fd = self._flush_locked()
            if fd is not None:
                self._fsync_dup(fd)
            if self._writer is None:
                with self._lock:
                    due = time.monotonic() >= self._next_resume_mono
                    if self._writer is None and not self._closed and due:
                        self._try_resume()
            else:  # a reserve released on EMFILE is taken again once descriptors are free
                descriptors.refill()


# loggers whose records may be made while the writer's lock is held (its own, the reserve's on EMFILE)
_UNDER_THE_LOCK = (log.name, descriptors.log.name)


class _McapLogHandler(logging.Handler):
    """Log records to ``/log``.

    The writer's own records (and the descriptor reserve's) are left out: they are logged while
    its lock is held (rotation, a failed write, a reserve released), so writing them back into it
    would deadlock; they still reach the other handlers (the journal). The thread-local guard keeps
    any other record from recursing into the handler.
    """

    def __init__(self, writer: LogWriter, level: int) -> None:
        super().__init__(level)
        self._writer = writer
        self._busy = threading.local()

    def emit(self, record: logging.LogRecord) -> None:
        if record.name in _UNDER_THE_LOCK or getattr(self._busy, "on", False):
            return
        self._busy.on = True
        try:
            message = topics.log_message(
                record.levelname,
                record.getMessage(),
                record.name,
                int(record.created * 1e9),
                record.pathname,
                record.lineno or 0,
            )
            self._writer.write_json(topics.LOG, message, time.monotonic_ns())
        except Exception:
            self.handleError(record)
        finally:
            self._busy.on = False
