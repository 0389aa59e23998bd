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
    start.add_argument("--head-mass-g", type=float, metavar="G",
                       help="mass of a head (mean of a weighed sample), g (default: plots.head_mass_g)")
    start.add_argument("--stem-mass-g", type=float, metavar="G",
                       help="mass of one stem without its head (sample mean), g (default: plots.stem_mass_g)")
    start.add_argument("--bar-friction", type=float, metavar="MU",
                       help="friction coefficient of the bar on the stems (default: plots.bar_friction)")
    start.add_argument("--bar-friction-fit", action=argparse.BooleanOptionalAction, default=None,
                       help="fit the bar's friction to this plot's trace, or not "
                            "(default: plots.bar_friction_fit)")
    start.add_argument("--remeasure", action="store_true",
                       help="measure a plot id that has a row already again (its row's attempt: 2, 3, ...)")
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
                ("head_mass_g", args.head_mass_g),
                ("stem_mass_g", args.stem_mass_g),
                ("bar_friction", args.bar_friction),
            )
            if value is not None
        }
        for key, value in overrides.items():
            if value <= 0 and key in ("length_mm", "height_mm", "spacing_mm", "beams"):
                raise CommandError(f"--{key.removesuffix('_mm')} must be positive, got {value}")
        if args.bar_friction_fit is not None:
            overrides["bar_friction_fit"] = int(args.bar_friction_fit)
        fields = {"remeasure": True} if args.remeasure else {}
        result = ask(args, "plot_start", plot_id=args.plot_id, overrides=overrides, **fields)
        if result.get("ended"):
            print(f"ended plot {result['ended']}")
        attempt = int(result.get("attempt") or 1)
        print(f"started plot {result['started']}" + (f" (attempt {attempt})" if attempt > 1 else ""))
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
