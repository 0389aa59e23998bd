"""How much a writer killed with SIGKILL loses: the age of the newest record on disk at the kill.

Why: the periodic flush (`recording.flush_interval_s`, run at half that period) bounds what a power
cut costs; under CPU load the flusher thread runs late. A writer subprocess logs a CAN frame every
~0.2 ms with flush_interval_s = 0.2; after 1.2 s it is killed, the file repaired, and the time between
the kill and the newest record kept is the loss. Prints the median and the largest loss of several
runs against the flush interval (the baseline of the same run: loss / interval). Machine load
lengthens the loss; that is the figure this reports, it is not a test.
Usage: python benchmarks/bench_flush_latency.py [runs]
"""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from stemflex.daemon.log.reader import McapScan
from stemflex.daemon.log.recovery import repair_in_place

FLUSH_INTERVAL_S = 0.2
WRITER = textwrap.dedent(
    f"""
    import sys, time
    from pathlib import Path
    from stemflex.config.recording import RecordingSettings
    from stemflex.daemon.log.writer import LogWriter
    from stemflex.drivers.records import RawRecord, RecordKind
    w = LogWriter(RecordingSettings(flush_interval_s={FLUSH_INTERVAL_S}, chunk_bytes=8192),
                  Path(sys.argv[1]), {{"settings": {{"json": "{{}}"}}}})
    print(w.current_path, flush=True)
    i = 0
    while True:
        w.write_raw("can0", RawRecord(RecordKind.CAN_FRAME, time.monotonic_ns(), time.time_ns(),
                                      i.to_bytes(8, "little"), 0x100, 8))
        i += 1
        time.sleep(0.0002)
    """
)


def one_loss_s() -> float:
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.Popen([sys.executable, "-c", WRITER, tmp], stdout=subprocess.PIPE, text=True)
        try:
            path = Path(proc.stdout.readline().strip())  # type: ignore[union-attr]
            time.sleep(1.2)
            killed_at = time.monotonic_ns()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
        repair_in_place(path)
        last = max(m.log_time_ns for m in McapScan(path).messages())
        return (killed_at - last) / 1e9


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    losses = [one_loss_s() for _ in range(runs)]
    med, worst = statistics.median(losses), max(losses)
    print(f"flush_interval_s = {FLUSH_INTERVAL_S}; {runs} kills (machine load lengthens the loss)")
    print(f"loss at SIGKILL: median {med * 1e3:.0f} ms (x{med / FLUSH_INTERVAL_S:.2f} of the interval), "
          f"largest {worst * 1e3:.0f} ms (x{worst / FLUSH_INTERVAL_S:.2f})")


if __name__ == "__main__":
    main()
