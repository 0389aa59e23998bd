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


def ask(args: argparse.Namespace, cmd: str, **fields: Any) -> dict[str, Any]:
    """Send one command to the daemon; a CommandError with the daemon's own words if it refuses."""
    from stemflex.daemon.service.control_socket import ControlError, request

    try:
        return request(args.socket or default_socket(), cmd, **fields)
    except ControlError as exc:
        raise CommandError(str(exc)) from None
