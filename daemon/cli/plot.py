"""`stemflex plot start|end|next`: mark plot boundaries on the running daemon."""

from __future__ import annotations

import argparse

from stemflex.daemon.cli import CommandError
from stemflex.daemon.cli._control import add_socket_argument, ask

HELP = "start, end or step to the next plot on the running daemon (control socket)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    start = sub.add_parser("start", help="start a plot (ends the open one first)")
    start.add_argument("plot_id", metavar="PLOT_ID")
    start.add_argument("--length", type=float, metavar="MM", help="stem length l of this plot, mm")
    start.add_argument("--height", type=float, metavar="MM", help="bar height h of this plot, mm")
    start.add_argument("--spacing", type=float, metavar="MM", help="stem spacing s of this plot, mm")
    start.add_argument("--beams", type=int, metavar="T", help="stems in the row t (default: counted)")
    add_socket_argument(start)
    end = sub.add_parser("end", help="end the open plot")
    add_socket_argument(end)
    nxt = sub.add_parser("next", help="end the open plot and start the next one of the plot plan")
    add_socket_argument(nxt)


def run(args: argparse.Namespace) -> int:
    if args.action == "start":
        overrides = {
            key: value
            for key, value in (
                ("length_mm", args.length),
                ("height_mm", args.height),
                ("spacing_mm", args.spacing),
                ("beams", args.beams),
            )
            if value is not None
        }
        for key, value in overrides.items():
            if value <= 0:
                raise CommandError(f"--{key.removesuffix('_mm')} must be positive, got {value}")
        result = ask(args, "plot_start", plot_id=args.plot_id, overrides=overrides)
        if result.get("ended"):
            print(f"ended plot {result['ended']}")
        print(f"started plot {result['started']}")
    elif args.action == "end":
        result = ask(args, "plot_end")
        print(f"ended plot {result['ended']}")
    else:
        result = ask(args, "plot_next")
        if result.get("ended"):
            print(f"ended plot {result['ended']}")
        if result.get("started"):
            plan = result.get("plan") or {}
            where = f" (plan: {plan['index']} of {plan['total']})" if plan.get("total") else ""
            print(f"started plot {result['started']}{where}")
        else:
            print("plot plan finished: no plot left")
    return 0
