"""`stemflex replay` (not implemented yet)."""

import argparse

from stemflex.daemon.cli import CommandError

HELP = "(not implemented yet)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    pass


def run(args: argparse.Namespace) -> int:
    raise CommandError("not implemented yet")
