"""What the control commands (`plot`, `tare`, `status`) share: the --socket option and the request."""

from __future__ import annotations

import argparse
import os
from typing import Any

from stemflex.daemon.cli import CommandError


def default_socket() -> str:
    """--socket's default: $STEMFLEX_CONTROL__SOCKET_PATH, else where the daemon puts it by default."""
    from stemflex.config.paths import default_socket_path

    return os.environ.get("STEMFLEX_CONTROL__SOCKET_PATH") or str(default_socket_path())


def add_socket_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--socket",
        metavar="PATH",
        default=None,
        help=f"the daemon's control socket, or tcp://HOST:PORT (default: {default_socket()})",
    )
    parser.add_argument(
        "--timeout", type=float, metavar="S", default=5.0, help="wait this long for the answer (default: 5 s)"
    )


def ask(args: argparse.Namespace, cmd: str, *, raw: bool = False, **fields: Any) -> dict[str, Any]:
    """Send one command to the daemon; a CommandError with the daemon's own words if it refuses.

    The result's text is made safe to print (``printable``) unless ``raw``: whatever the daemon
    holds, printing it never fails and never moves the terminal's cursor.
    """
    from stemflex.daemon.service.control_socket import ControlError, request

    try:
        result = request(args.socket or default_socket(), cmd, timeout_s=args.timeout, **fields)
    except ControlError as exc:
        raise CommandError(printable(str(exc))) from None
    return result if raw else printable(result)


def printable(value: Any) -> Any:
    """``value`` with every character that is not printable text (controls, bidi overrides, lone
    surrogates, line separators) in strings and keys written as an escape such as \\u202e."""
    if isinstance(value, str):
        return value if value.isprintable() else "".join(map(_escape, value))
    if isinstance(value, dict):
        return {printable(k): printable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [printable(v) for v in value]
    return value


def _escape(ch: str) -> str:
    if ch.isprintable():
        return ch
    code = ord(ch)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"
