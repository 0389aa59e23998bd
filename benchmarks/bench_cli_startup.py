"""Start-up of the commands users run most: `stemflex solve` (one configuration) and `stemflex replay`.

Why: a command should pay only for the imports it needs (`solve` needs numpy and the PRBM, not scipy,
mcap or python-can). Prints the median wall time of several whole-process runs of each command, the
same for a bare `python -c pass` as the baseline of the interpreter itself (ratio = command / bare
interpreter), and, from `python -X importtime`, the cumulative import time of the heaviest top-level
modules `stemflex solve` loads. Absolute times depend on how busy the machine is; compare the ratios.
Usage: python benchmarks/bench_cli_startup.py [runs]
"""

from __future__ import annotations

import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SOLVE = ["solve", "--length", "180", "--height", "165", "--spacing", "24.9", "--beams", "6", "--ei", "63000"]
HEAVY = ("scipy", "matplotlib", "mcap", "can", "serial", "pydantic", "pydantic_settings")


def stemflex_cmd() -> list[str]:
    exe = shutil.which("stemflex", path=str(Path(sys.executable).parent))
    return [exe] if exe else [sys.executable, "-m", "stemflex.daemon.cli"]


def median_wall_s(cmd: list[str], runs: int) -> float:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def solve_imports_us() -> dict[str, int]:
    """Import time (us, summed over its modules) of each heavy package that `stemflex solve` imports."""
    cmd = [sys.executable, "-X", "importtime", "-m", "stemflex.daemon.cli", *SOLVE]
    err = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=ROOT).stderr
    out: dict[str, int] = {}
    for line in err.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+\d+ \|\s*(\S+)$", line)
        if m and (top := m.group(2).split(".")[0]) in HEAVY:
            out[top] = out.get(top, 0) + int(m.group(1))
    return out


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 7
    with tempfile.TemporaryDirectory() as tmp:
        replay = ["replay", str(ROOT / "replay_data" / "socem_session.mcap"), "-o", f"{tmp}/x.csv"]
        bare = median_wall_s([sys.executable, "-c", "pass"], runs)
        solve = median_wall_s([*stemflex_cmd(), *SOLVE], runs)
        rep = median_wall_s([*stemflex_cmd(), *replay], runs)
    print(f"median of {runs} runs (machine load disturbs absolute times; compare ratios)")
    print(f"python -c pass            {bare * 1e3:7.0f} ms")
    print(f"stemflex solve (one row)  {solve * 1e3:7.0f} ms  x{solve / bare:.1f} of the bare interpreter")
    print(f"stemflex replay socem     {rep * 1e3:7.0f} ms  x{rep / bare:.1f} of the bare interpreter")
    heavy = solve_imports_us()
    listed = ", ".join(f"{k} {v / 1e3:.0f} ms" for k, v in sorted(heavy.items(), key=lambda kv: -kv[1]))
    print("heavy packages imported by `stemflex solve`: " + (listed or "none"))


if __name__ == "__main__":
    main()
