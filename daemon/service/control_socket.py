"""The control socket: a small JSON-lines protocol between the `stemflex` CLI and the running daemon.

One request per line, one reply per line, UTF-8 JSON objects::

    -> {"cmd": "plot_start", "plot_id": "A-17", "overrides": {"length_mm": 190}}
    <- {"ok": true, "result": {...}}
    <- {"ok": false, "error": "no plot is open"}

Commands: ``status``, ``plot_start``, ``plot_end``, ``plot_next``, ``tare`` (the service defines
what they do). The Unix socket is created owner-only or owner+group (0600/0660) so only the
operators' group can steer the cart; a TCP listener exists only when the settings ask for one and
binds 127.0.0.1 unless told otherwise. A bad request gets an error reply and is counted; it never
takes the server down.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
import socketserver
import stat
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from stemflex.config.errors import StemflexError

log = logging.getLogger(__name__)

MAX_LINE_BYTES = 64 * 1024
IDLE_TIMEOUT_S = 60.0
COMMANDS = ("status", "plot_start", "plot_end", "plot_next", "tare")

Handler = Callable[[dict[str, Any]], dict[str, Any]]


class ControlError(StemflexError):
    """The control socket cannot be served or reached; the message says which and why."""


class _Counters:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.requests = 0
        self.rejected = 0
        self.errors: dict[str, int] = {}

    def reject(self, reason: str) -> None:
        with self.lock:
            self.rejected += 1
            self.errors[reason] = self.errors.get(reason, 0) + 1


class _RequestHandler(socketserver.StreamRequestHandler):
    timeout = IDLE_TIMEOUT_S
    server: _UnixServer | _TcpServer

    def handle(self) -> None:
        owner: ControlServer = self.server.owner
        while True:
            try:
                line = self.rfile.readline(MAX_LINE_BYTES + 1)
            except (TimeoutError, OSError):
                return
            if not line:
                return
            if len(line) > MAX_LINE_BYTES and not line.endswith(b"\n"):
                owner.counters.reject("line_too_long")
                self._reply({"ok": False, "error": f"request longer than {MAX_LINE_BYTES} bytes"})
                return
            if not line.strip():
                continue
            self._reply(owner.dispatch(line))

    def _reply(self, reply: dict[str, Any]) -> None:
        with contextlib.suppress(OSError):
            self.wfile.write(json.dumps(reply, separators=(",", ":"), default=str).encode() + b"\n")
            self.wfile.flush()


class _UnixServer(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
    daemon_threads = True
    request_queue_size = 64  # listen backlog: a burst of CLI calls must not get EAGAIN
    owner: ControlServer


class _TcpServer(socketserver.ThreadingMixIn, socketserver.TCPServer):
    daemon_threads = True
    request_queue_size = 64
    allow_reuse_address = True
    owner: ControlServer


class ControlServer:
    """Serves ``handler(request) -> result dict`` on a Unix socket (and TCP on request), on threads.

    ``handler`` may raise ``ValueError`` (or ``ControlError``) for a request it refuses: the client
    gets ``{"ok": false, "error": str(exc)}``. Any other exception is logged and reported the same
    way, so one bad request never stops the server.
    """

    def __init__(
        self,
        handler: Handler,
        socket_path: Path | str,
        *,
        mode: int = 0o660,
        tcp_address: tuple[str, int] | None = None,
    ) -> None:
        if mode & 0o007:
            raise ControlError(f"socket mode {mode:#o} would let every user steer the daemon")
        self.handler = handler
        self.socket_path = Path(socket_path)
        self.mode = mode
        self.tcp_address = tcp_address
        self.counters = _Counters()
        self._servers: list[socketserver.BaseServer] = []
        self._threads: list[threading.Thread] = []

    # -- serving ------------------------------------------------------------------------------
    def start(self) -> None:
        """Bind (removing a stale socket left by a crash) and serve on background threads."""
        _prepare_path(self.socket_path)
        old_umask = os.umask(0o777 & ~self.mode)
        try:
            unix = _UnixServer(str(self.socket_path), _RequestHandler)
        except OSError as exc:
            raise ControlError(f"cannot create control socket {self.socket_path}: {exc}") from None
        finally:
            os.umask(old_umask)
        os.chmod(self.socket_path, self.mode)
        unix.owner = self
        self._serve(unix, "control-unix")
        if self.tcp_address is not None:
            try:
                tcp = _TcpServer(self.tcp_address, _RequestHandler)
            except OSError as exc:
                self.close()
                raise ControlError(
                    f"cannot listen on {self.tcp_address[0]}:{self.tcp_address[1]}: {exc}"
                ) from None
            tcp.owner = self
            self._serve(tcp, "control-tcp")
            host, port = tcp.server_address[:2]
            self.tcp_address = (str(host), int(port))
            log.warning("control also listens on TCP %s:%d", *self.tcp_address)
        log.info("control socket %s (mode %#o)", self.socket_path, self.mode)

    def _serve(self, server: socketserver.BaseServer, name: str) -> None:
        thread = threading.Thread(
            target=server.serve_forever, kwargs={"poll_interval": 0.2}, name=name, daemon=True
        )
        thread.start()
        self._servers.append(server)
        self._threads.append(thread)

    def close(self) -> None:
        """Stop listening and remove the socket file (only if it is still ours)."""
        for server in self._servers:
            server.shutdown()
            server.server_close()
        for thread in self._threads:
            thread.join(timeout=2.0)
        if self._servers:
            with contextlib.suppress(FileNotFoundError):
                if stat.S_ISSOCK(self.socket_path.lstat().st_mode):
                    self.socket_path.unlink()
        self._servers.clear()
        self._threads.clear()

    def __enter__(self) -> ControlServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- one request --------------------------------------------------------------------------
    def dispatch(self, line: bytes) -> dict[str, Any]:
        """Parse, check and handle one request line; always returns a reply (never raises)."""
        with self.counters.lock:
            self.counters.requests += 1
        try:
            request = json.loads(line)
        except (ValueError, UnicodeDecodeError) as exc:
            self.counters.reject("not_json")
            return {"ok": False, "error": f"request is not JSON: {exc}"}
        if not isinstance(request, dict):
            self.counters.reject("not_object")
            return {"ok": False, "error": "request must be a JSON object"}
        cmd = request.get("cmd")
        if cmd not in COMMANDS:
            self.counters.reject("unknown_command")
            return {"ok": False, "error": f"unknown command {cmd!r} (known: {', '.join(COMMANDS)})"}
        try:
            return {"ok": True, "result": self.handler(request)}
        except (ValueError, ControlError) as exc:
            self.counters.reject("refused")
            return {"ok": False, "error": str(exc)}
        except Exception as exc:
            log.exception("control command %s failed", cmd)
            self.counters.reject("internal_error")
            return {"ok": False, "error": f"internal error: {type(exc).__name__}: {exc}"}


def _prepare_path(path: Path) -> None:
    """Make the socket's folder; remove a stale socket, refuse a live one or a non-socket file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        st = path.lstat()
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(st.st_mode):
        raise ControlError(f"{path} exists and is not a socket: refusing to replace it")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    probe.settimeout(1.0)
    try:
        probe.connect(str(path))
    except OSError:
        log.info("removing stale control socket %s", path)
        path.unlink()
    else:
        raise ControlError(f"another stemflex daemon is already listening on {path}")
    finally:
        probe.close()


# -- client -----------------------------------------------------------------------------------
def request(address: Path | str, cmd: str, *, timeout_s: float = 5.0, **fields: Any) -> dict[str, Any]:
    """Send one command and return its ``result``; ControlError with the daemon's message otherwise.

    ``address``: a socket path, or ``tcp://HOST:PORT`` for a daemon that listens on TCP.
    """
    text = str(address)
    sock = _connect(text, timeout_s)
    try:
        sock.sendall(json.dumps({"cmd": cmd, **fields}).encode() + b"\n")
        with sock.makefile("rb") as f:
            line = f.readline(16 * MAX_LINE_BYTES)
    except TimeoutError:
        raise ControlError(f"no answer from the daemon at {text} within {timeout_s:g} s") from None
    except OSError as exc:
        raise ControlError(f"lost the connection to {text}: {exc}") from None
    finally:
        sock.close()
    if not line:
        raise ControlError(f"the daemon at {text} closed the connection without answering")
    try:
        reply = json.loads(line)
    except ValueError:
        raise ControlError(f"the daemon at {text} sent something that is not JSON") from None
    if not reply.get("ok"):
        raise ControlError(str(reply.get("error", "request refused")))
    result = reply.get("result")
    return result if isinstance(result, dict) else {}


def _connect(address: str, timeout_s: float) -> socket.socket:
    if address.startswith("tcp://"):
        host, _, port = address[len("tcp://") :].rpartition(":")
        if not host or not port.isdigit():
            raise ControlError(f"bad TCP address {address!r}: use tcp://HOST:PORT")
        try:
            return socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s)
        except OSError as exc:
            raise ControlError(f"cannot reach the daemon at {address}: {exc}") from None
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout_s)
    try:
        sock.connect(address)
    except FileNotFoundError:
        sock.close()
        raise ControlError(
            f"no control socket at {address}: is `stemflex run` running? (--socket PATH)"
        ) from None
    except PermissionError:
        sock.close()
        raise ControlError(f"permission denied on {address}: are you in the daemon's group?") from None
    except OSError as exc:
        sock.close()
        raise ControlError(f"cannot reach the daemon at {address}: {exc}") from None
    return sock
