"""`stemflex tare`: zero the force on the running daemon."""

from __future__ import annotations

import argparse

from stemflex.daemon.cli._control import add_socket_argument, ask

HELP = "tare the load cell of the running daemon (control socket)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_socket_argument(parser)


def run(args: argparse.Namespace) -> int:
    ask(args, "tare")
    print("tared")
    return 0
