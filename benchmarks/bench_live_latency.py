"""Plot end -> row with heads, stem weight and friction, through the whole live daemon, against its
baseline without the solve ahead and the stand-in across geometries, in the same run.

What: N wheat-like plots (benchmarks/wheat_plots.py, drawn by --seed: l 600-1000 mm, h/l 0.5-0.85,
3-5 stems, s 8-25 mm with s/l >= 0.012, heads 1-4 g, stems 0.5-1.5 g, mu 0-0.3, EI lognormal around
40,000 N*mm^2, the bar at 150-400 mm/s), each plot's trace drawn by the reference itself (`stemflex
simulate`, --segments 12, bar steps of --step 8 mm: a few seconds each), cached in
benchmarks/.work/live-latency/ (a second run draws none; delete the folder to draw them again).

How: per variant a fresh data folder (cold: no ratio kept) and a fresh `stemflex run` subprocess
(tests/daemon_harness.py) reading the SOCEM emulator on a pty, which plays the plots gated
(tests/gated_drive.py: the bar stands at each plot's start until released). Per plot: the plot
started through the control CLI with its geometry, masses and friction (an operator with a weighed
sample: the true values here), or with `plot next` when the plots are the daemon's plan (`--plan
plan.csv`, the override columns of daemon/service/plot_plan.py); the bar travelled (until the daemon
has seen it stand at the plot's end); --pause s (20: the cart moving on); then `plot end` on the
control socket, which the daemon answers once it has the plot's row. Measured: that request's wall
time (the latency), whether the row is pending (flag loads_pending: the live 2 s bound ran out; a
replay gives its EI), the row's EI against the EI the trace was drawn with, the worker's runs
(`stemflex status --json`, pipeline.loads) while the plot was open and across its end, and the
daemon's start-up (process start -> READY=1). --replay: then `stemflex replay` of each session's log
(a process, no time bound): the EI the pending rows did not get live, and the replay's wall time.

Variants (--variants), each with the plots started one by one and as a plan (--plan both, the
default; one, plan): baseline (`solver.loads_solve_ahead = false`, `solver.loads_approximate_live =
false`: the plot end asks for its nodes and waits 2 s at most), ahead (the open plot solved ahead
while the bar travels) and default (the settings' defaults: also the correction across geometries
standing in for a node not done by the bound, flag loads_approximate). All have
`plots.idle_end_s = 0`: the plot ends when the operator says so, after the pause. Printed per plot
and per variant, then the ratios variant / baseline (of the medians, the p90s, the start-ups, and
plot by plot). The sessions' folders (data, the daemons' logs) are made in the temporary folder
(the sockets' paths must stay short) and removed unless --keep. The default (6 plots, 20 s, both
ways, 3 variants: 6 daemons) takes about 18 min on a 2-core machine, plus a minute to draw the
traces the first time.

    nice python benchmarks/bench_live_latency.py [--plots 6] [--seed 7] [--pause 20] [--plan both]
        [--segments 12] [--step 8] [--work benchmarks/.work/live-latency] [--replay] [--keep]
        [--variants baseline,ahead,default]
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from daemon_harness import CLI, Daemon
from gated_drive import HUNG_S, daemon_status, travel, wait_held
from live_sessions import DEFAULT_WORK
from stemflex.daemon.cli import main as cli_main
from stemflex.daemon.results.plots_csv import read_rows
from stemflex.daemon.service.control_socket import request
from stemflex.daemon.service.plot_plan import OVERRIDE_COLUMNS
from stemflex.drivers.emulators.player import PlayerConfig
from stemflex.drivers.emulators.socem import SocemEmulator
from stemflex.drivers.emulators.trace import PlotRun, Trace
from wheat_plots import Plot, design, overrides_of

RESOLUTION_MM = 0.254  # the SOCEM prints 0.01 in
RATE_HZ, NOISE_N = 1000.0, 0.0005  # the SOCEM's lines/s; its force noise, N
HELD_S = 0.5  # the bar standing before each plot's start, s
WITHIN_S = 0.25  # the plot end's target
STEMS = (3, 5)
REPLAY_HUNG_S = 3600.0  # a bound for a hung replay (its loads' runs are unbounded), not a measure
# the variants: (solver.loads_solve_ahead, solver.loads_approximate_live); "default" is the settings'
VARIANTS = {"baseline": (False, False), "ahead": (True, False), "default": (True, True)}


def start_args(p: Plot) -> list[str]:
    """The plot's geometry, masses and friction as `plot start` (and `stemflex simulate`) take them."""
    w = p.loads
    return ["--length", f"{p.length_mm:g}", "--height", f"{p.height_mm:g}", "--spacing", f"{p.spacing_mm:g}",
            "--beams", str(p.stems), "--head-mass-g", f"{w.head_mass_g:g}",
            "--stem-mass-g", f"{w.stem_mass_g:g}", "--bar-friction", f"{w.bar_friction:g}"]  # fmt: skip


def trace_of(p: Plot, segments: int, step_mm: float, work: Path) -> Path:
    """The plot's trace as `stemflex simulate -o` writes it, drawn once: named by what draws it."""
    drawn = [*start_args(p), "--ei", f"{p.ei_n_mm2:g}", "--segments", str(segments), "--step", f"{step_mm:g}"]
    out = work / ("_".join(a.lstrip("-") for a in drawn) + ".csv")
    if not out.is_file():
        work.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(".tmp")
        with contextlib.redirect_stdout(io.StringIO()):
            if cli_main(["simulate", *drawn, "--json", "-o", str(tmp)]) != 0:
                raise RuntimeError(f"stemflex simulate {' '.join(drawn)} failed")
        tmp.replace(out)
    return out


def write_plan(plots: list[Plot], path: Path) -> None:
    """The plots as the daemon's plan: plot_id and the plan's own spelling of each override."""
    keys = list(overrides_of(plots[0]))
    assert all(OVERRIDE_COLUMNS.get(k) == k for k in keys), keys  # the plan reads these columns as they are
    with path.open("w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow(["plot_id", *keys])
        out.writerows([p.plot_id, *(overrides_of(p)[k] for k in keys)] for p in plots)


@dataclass
class Measure:
    plot: Plot
    latency_s: float
    row: dict[str, str]
    at_start: dict[str, Any]  # pipeline.loads once the plot was started
    at_end: dict[str, Any]  # ... just before its plot end
    after_end: dict[str, Any]  # ... just after the plot end's answer
    replayed: dict[str, str] = field(default_factory=dict)  # --replay: the row a replay of the log gives

    @property
    def pending(self) -> bool:
        return "loads_pending" in self.row.get("flags", "")

    @property
    def approximate(self) -> bool:
        return "loads_approximate" in self.row.get("flags", "")

    @property
    def ei_error(self) -> float:
        """The live row's EI against the drawn EI, % (nan: no EI in the row)."""
        return ei_error(self.row, self.plot)

    @property
    def replay_error(self) -> float:
        return ei_error(self.replayed, self.plot)


def ei_error(row: dict[str, str], p: Plot) -> float:
    """A row's EI against the EI the trace was drawn with, % (nan: no EI in the row)."""
    text = row.get("ei_n_mm2", "")
    return 100.0 * (float(text) / p.ei_n_mm2 - 1.0) if text else math.nan


@dataclass
class Session:
    variant: str  # a key of VARIANTS
    plan: bool
    startup_s: float = math.nan
    replay_s: float = math.nan  # --replay: the replay's wall time (a process, unbounded solves)
    daemon_cpu_s: float = math.nan  # the daemon's process, by its end
    worker_cpu_s: float = math.nan  # its child processes (the loads' worker), by the daemon's end
    wall_s: float = math.nan  # READY -> the last plot end's answer
    measures: list[Measure] = field(default_factory=list)
    last: dict[str, Any] = field(default_factory=dict)  # pipeline.loads before the daemon stopped

    @property
    def label(self) -> str:
        return f"{'plan' if self.plan else 'one by one'}, {self.variant}"


def loads_status(daemon: Daemon) -> dict[str, Any]:
    loads = daemon_status(daemon.socket)["pipeline"]["loads"]
    if loads is None:
        raise RuntimeError("the daemon's status has no pipeline.loads (no loads worker)")
    return dict(loads)


def run_session(
    plots: list[Plot],
    traces: list[Path],
    workdir: Path,
    variant: str,
    plan: bool,
    pause_s: float,
    replay: bool = False,
) -> Session:
    """The plots through a fresh daemon with a fresh data folder."""
    workdir.mkdir()
    config = workdir / "stemflex.toml"
    ahead, stand_in = VARIANTS[variant]
    solver = (f"[solver]\nloads_solve_ahead = {str(ahead).lower()}\n"
              f"loads_approximate_live = {str(stand_in).lower()}\n")  # fmt: skip
    config.write_text("[plots]\nidle_end_s = 0\n" + solver)
    run_args = ["--config", str(config), "--profile", "socem"]
    if plan:
        write_plan(plots, workdir / "plan.csv")
        run_args += ["--plan", str(workdir / "plan.csv")]
    runs = [PlotRun(Trace.from_csv(t), HELD_S, p.speed_mm_s) for p, t in zip(plots, traces, strict=True)]
    emulator = SocemEmulator(runs, PlayerConfig(rate_hz=RATE_HZ, noise_n=NOISE_N, seed=3, gated=True))
    session = Session(variant, plan)
    port = emulator.start()
    try:
        with Daemon(workdir, [*run_args, "--port", port]) as daemon:
            t0 = time.monotonic()
            session.startup_s = daemon.start(ready_timeout_s=120.0) - t0
            for k, p in enumerate(plots):
                wait_held(daemon.socket, emulator, k, RESOLUTION_MM)
                if plan:
                    daemon.cli("plot", "next")
                else:
                    daemon.cli("plot", "start", p.plot_id, *start_args(p))
                at_start = loads_status(daemon)
                travel(daemon.socket, emulator, k, RESOLUTION_MM)
                time.sleep(pause_s)
                at_end = loads_status(daemon)
                t = time.perf_counter()
                ended = request(daemon.socket, "plot_end", timeout_s=HUNG_S + 10)
                latency = time.perf_counter() - t
                after_end = loads_status(daemon)
                assert ended.get("ended") == p.plot_id, ended
                row = _row(daemon.data_dir / "plots.csv", p.plot_id)
                session.measures.append(Measure(p, latency, row, at_start, at_end, after_end))
                print(f"  {session.label}: {p.plot_id} {1e3 * latency:.0f} ms", flush=True)
            session.last = loads_status(daemon)
            session.wall_s = time.monotonic() - t0 - session.startup_s
            assert daemon.proc is not None
            session.daemon_cpu_s = cpu_s(daemon.proc.pid)
            session.worker_cpu_s = sum(cpu_s(child) for child in children(daemon.proc.pid))
            rc, _ = daemon.terminate(timeout_s=HUNG_S)
            if rc != 0:
                raise RuntimeError(f"the daemon exited {rc}:\n{daemon.output()}")
    finally:
        emulator.stop()
    if replay:
        replay_session(session, daemon.data_dir, workdir / "replay.csv")
    return session


def replay_session(session: Session, data: Path, out: Path) -> None:
    """`stemflex replay` of the session's log, no bound: the EI the pending rows lacked live."""
    logs = map(str, sorted(data.glob("*.mcap")))
    cmd = [*CLI, "replay", *logs, "-o", str(out), "--jobs", "1", "--no-progress"]
    t = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=REPLAY_HUNG_S)
    session.replay_s = time.monotonic() - t
    if proc.returncode != 0:
        raise RuntimeError(f"the replay failed ({proc.returncode}): {proc.stderr}")
    rows = {r["plot_id"]: r for r in read_rows(out)}
    for m in session.measures:
        m.replayed = rows.get(m.plot.plot_id, {})


def cpu_s(pid: int) -> float:
    """User + system CPU of a process so far, s (/proc/PID/stat; 0 if it has ended)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def children(pid: int) -> list[int]:
    """The child processes of ``pid`` (every thread's), from /proc."""
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError):
            out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _row(path: Path, plot_id: str) -> dict[str, str]:
    """The plot's row in plots.csv (written before the plot end's answer; a hung write is waited for)."""
    deadline = time.monotonic() + HUNG_S
    while True:
        rows = [r for r in read_rows(path) if r["plot_id"] == plot_id] if path.is_file() else []
        if rows:
            return rows[-1]
        if time.monotonic() > deadline:
            raise RuntimeError(f"no row of {plot_id} in {path}")
        time.sleep(0.05)


def print_session(s: Session) -> None:
    replayed = f", replay {s.replay_s:.0f} s" if math.isfinite(s.replay_s) else ""
    print(
        f"\n{s.label}: start-up {s.startup_s:.2f} s, plots {s.wall_s:.0f} s; CPU by then: daemon "
        f"{s.daemon_cpu_s:.1f} s, loads' worker {s.worker_cpu_s:.1f} s{replayed}"
    )
    print("plot  l mm   h/l   s mm  t  EI true  head g stem g  mu     mm/s  end ms  EI err %  "
          "replay %  runs open/end  solves  flags")  # fmt: skip
    for m in s.measures:
        p = m.plot
        during = m.at_end["runs_computed"] - m.at_start["runs_computed"]
        across = m.after_end["runs_computed"] - m.at_end["runs_computed"]
        solves = m.at_end["solves_ahead"] - m.at_start["solves_ahead"]
        print(f"{p.plot_id:<5} {p.length_mm:<6g} {p.height_mm / p.length_mm:.3f} {p.spacing_mm:<5g} "
              f"{p.stems}  {p.ei_n_mm2:<8.0f} {p.loads.head_mass_g:<6g} {p.loads.stem_mass_g:<6g} "
              f"{p.loads.bar_friction:<6g} {p.speed_mm_s:<5g} {1e3 * m.latency_s:6.0f}  {m.ei_error:+8.3f}  "
              f"{m.replay_error:+8.3f}  {during:>4} / {across:<4}    {solves:>6}  "
              f"{m.row.get('flags', '')}")  # fmt: skip


def figures(s: Session) -> dict[str, float]:
    lat = [m.latency_s for m in s.measures]
    errors = [abs(m.ei_error) for m in s.measures if math.isfinite(m.ei_error)]
    replayed = [abs(m.replay_error) for m in s.measures if math.isfinite(m.replay_error)]
    return {
        "median_ms": 1e3 * statistics.median(lat),
        "p90_ms": 1e3 * float(np.percentile(lat, 90)),
        "within": sum(x <= WITHIN_S for x in lat),
        "pending": sum(m.pending for m in s.measures),
        "approximate": sum(m.approximate for m in s.measures),
        "err_median": statistics.median(errors) if errors else math.nan,
        "err_max": max(errors) if errors else math.nan,
        "replay_median": statistics.median(replayed) if replayed else math.nan,
        "replay_max": max(replayed) if replayed else math.nan,
        "runs": s.last["runs_computed"],
        "waiting": s.last["runs_waiting"],
        "failed": s.last["runs_failed"],
        "solves_ahead": s.last["solves_ahead"],
        "startup_s": s.startup_s,
    }


def print_summary(sessions: list[Session]) -> None:
    n = len(sessions[0].measures)
    print(f"\nvariant                    median ms  p90 ms  <= {1e3 * WITHIN_S:.0f} ms  pending  stood in  "
          "|EI err| % med/max  runs (waiting, failed)  solves ahead  start-up s")  # fmt: skip
    by = {(s.plan, s.variant): s for s in sessions}
    table = {key: figures(s) for key, s in by.items()}
    for s in sessions:
        f = table[(s.plan, s.variant)]
        print(f"{s.label:<26} {f['median_ms']:9.0f}  {f['p90_ms']:6.0f}  {f['within']:>4} of {n:<3} "
              f"{f['pending']:>4}     {f['approximate']:>4}      "
              f"{f['err_median']:6.3f} / {f['err_max']:<6.3f}    "
              f"{f['runs']:>4} ({f['waiting']}, {f['failed']})          {f['solves_ahead']:>5}        "
              f"{f['startup_s']:6.2f}")  # fmt: skip
        if math.isfinite(s.replay_s):
            print(f"{'':<26} its log replayed: |EI err| % median {f['replay_median']:.3f}, "
                  f"max {f['replay_max']:.3f}; {s.replay_s:.0f} s")  # fmt: skip
    for plan, variant in sorted(by):
        if variant == "baseline" or (plan, "baseline") not in by:
            continue
        a, b = table[(plan, variant)], table[(plan, "baseline")]
        print(f"{'plan' if plan else 'one by one'}: {variant} / baseline: "
              f"median x{a['median_ms'] / b['median_ms']:.3f}, "
              f"p90 x{a['p90_ms'] / b['p90_ms']:.3f}, start-up x{a['startup_s'] / b['startup_s']:.3f}; "
              f"within {WITHIN_S * 1e3:.0f} ms {a['within']} against {b['within']}, "
              f"pending {a['pending']} against {b['pending']}")  # fmt: skip
        pairs = zip(by[(plan, variant)].measures, by[(plan, "baseline")].measures, strict=True)
        ratios = [f"{x.plot.plot_id} x{x.latency_s / y.latency_s:.3f}" for x, y in pairs]
        print(f"  plot by plot: {', '.join(ratios)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--plots", type=int, default=6, help="plots of each session")
    parser.add_argument("--seed", type=int, default=7, help="the plots' draw (wheat_plots.design)")
    parser.add_argument("--pause", type=float, default=20.0, help="s from the bar's stop to the plot end")
    parser.add_argument(
        "--plan",
        choices=("both", "one", "plan"),
        default="both",
        help="plots started one by one, as the daemon's plan (plot next), or both ways",
    )
    parser.add_argument("--segments", type=int, default=12, help="the reference's segments per stem")
    parser.add_argument("--step", type=float, default=8.0, help="the reference's largest bar step, mm")
    parser.add_argument("--work", type=Path, default=DEFAULT_WORK / "live-latency", help="the traces' cache")
    parser.add_argument("--replay", action="store_true", help="replay each session's log (no bound): its EI")
    parser.add_argument("--keep", action="store_true", help="keep the sessions' data folders and logs")
    parser.add_argument("--variants", default=",".join(VARIANTS),
                        help=f"comma-separated, of (solve ahead, stand-in): {VARIANTS}")  # fmt: skip
    args = parser.parse_args()
    began = time.monotonic()
    plots = design(args.plots, args.seed, STEMS)
    t0 = time.monotonic()
    traces = [trace_of(p, args.segments, args.step, args.work) for p in plots]
    print(
        f"traces ({args.segments} segments, bar steps {args.step:g} mm) in {args.work}: "
        f"{time.monotonic() - t0:.1f} s"
    )
    modes = {"both": (False, True), "one": (False,), "plan": (True,)}[args.plan]
    sessions = []
    tmp = Path(tempfile.mkdtemp(prefix="live-latency."))  # short: the sockets' paths (108 bytes) are in it
    for plan in modes:
        for variant in args.variants.split(","):
            folder = tmp / f"{'plan' if plan else 'one'}-{variant}"
            sessions.append(run_session(plots, traces, folder, variant, plan, args.pause, args.replay))
    if args.keep:
        print(f"the sessions' folders (data, daemon logs) kept in {tmp}")
    else:
        shutil.rmtree(tmp)
    for s in sessions:
        print_session(s)
    print_summary(sessions)
    load = Path("/proc/loadavg").read_text().split()[:3]
    print(f"\nwall {time.monotonic() - began:.0f} s; load average at the end {' '.join(load)}")


if __name__ == "__main__":
    main()
