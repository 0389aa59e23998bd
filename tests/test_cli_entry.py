"""The console script is installed and dispatches to its subcommands."""

import shutil
import subprocess
import sys

from stemflex.daemon.cli import COMMANDS


def test_console_script_lists_every_command() -> None:
    exe = shutil.which("stemflex") or [sys.executable, "-m", "stemflex.daemon.cli"]
    cmd = [exe] if isinstance(exe, str) else exe
    out = subprocess.run([*cmd, "--help"], capture_output=True, text=True, check=True).stdout
    for name in COMMANDS:
        assert name in out


def test_version_flag() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "stemflex.daemon.cli", "--version"], capture_output=True, text=True, check=True
    ).stdout
    assert out.startswith("stemflex ")
