"""Where the daemon's files live by default: the control socket under the runtime directory."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

DEFAULT_RUNTIME_DIR = Path("/run/stemflex")
SOCKET_NAME = "control.sock"


def default_socket_path(environ: Mapping[str, str] | None = None) -> Path:
    """``$RUNTIME_DIRECTORY/control.sock`` under systemd (its first entry), else under /run/stemflex."""
    env = os.environ if environ is None else environ
    runtime = env.get("RUNTIME_DIRECTORY", "").split(":")[0]
    return (Path(runtime) if runtime else DEFAULT_RUNTIME_DIR) / SOCKET_NAME
