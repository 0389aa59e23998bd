"""The service's `status` (what `stemflex status` and the screens show), read from its parts.

Called on the control socket's and the screens' threads while the loop runs: it only takes
snapshots and never raises for a part caught mid-update.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from stemflex.daemon.service.notify import watchdog_interval_s

if TYPE_CHECKING:
    from stemflex.daemon.service.loop import Service


@dataclass
class LoopStats:
    """What the loop counts and judges (written by the loop thread, read by `status` on others)."""

    started_mono: float
    records: dict[str, int] = field(default_factory=dict)  # per source, since start
    rates: dict[str, float] = field(default_factory=dict)  # per source, records/s over the last tick
    gaps: int = 0
    healthy: bool = True
    health_reason: str = ""
    last_watchdog_mono: float = 0.0  # 0: no ping yet
    ready_mono: float | None = None  # when the service said READY: a silent device is stale from there


def service_status(service: Service) -> dict[str, Any]:
    """What `stemflex status` shows (JSON-able). Read from other threads: only snapshots."""
    writer = service.writer
    sink = service.sink
    pipeline_status: dict[str, Any] = {}
    if service.pipeline is not None:
        try:
            pipeline_status = dict(service.pipeline.status())
        except Exception as exc:  # a snapshot taken mid-update must not break `status`
            pipeline_status = {"error": str(exc)}
    disk_free = _free_bytes(service)
    device_ok, device_message = service.device_state()
    stats = service.stats
    return {
        "state": service.state,
        # not healthy without a device either (the watchdog goes on: a restart plugs no cable in)
        "healthy": stats.healthy and device_ok,
        "health_problem": stats.health_reason or (None if device_ok else f"no device: {device_message}"),
        "device_ok": device_ok,
        "device_message": device_message,
        "live_force_n": pipeline_status.get("live_force_n"),
        "zero_offset_n": pipeline_status.get("zero_offset_n"),
        "tare_due": bool(pipeline_status.get("tare_due")),
        "uptime_s": round(time.monotonic() - stats.started_mono, 3),
        "pid": os.getpid(),
        "sources": {
            name: {"records": count, "rate_hz": round(stats.rates.get(name, 0.0), 1)}
            for name, count in sorted(_snapshot(stats.records).items())
        },
        "gaps": stats.gaps,
        "pipeline_errors": service.pipeline_errors,
        "reopening": service.reopening(),
        "pipeline": pipeline_status,
        "plan": service.commands.plan_position() if service.plan is not None else None,
        "last_result": sink.last_row if sink else None,
        "plots_written": sink.rows_written if sink else 0,
        "plots_pending": len(sink.rows_pending) if sink else 0,
        "csv_error": sink.csv_error if sink else None,
        "plots_rejected": sink.rows_rejected if sink else 0,
        "rejected_error": sink.rejected_error if sink else None,
        "recording": {
            "file": str(writer.current_path) if writer is not None and writer.current_path else None,
            "healthy": bool(writer.healthy) if writer is not None else False,
            "stop_reason": writer.stop_reason if writer is not None else None,
            "messages": int(writer.messages) if writer is not None else 0,
            **(writer.outage_stats() if writer is not None else {}),
        },
        "disk_free_bytes": disk_free,
        "disk_low": disk_free is not None
        and disk_free < service.settings.service.min_disk_free_warning_bytes,
        "data_dir": str(service.settings.data_dir),
        "recovered": service.recovered,
        "control": {
            "requests": service.control.counters.requests if service.control else 0,
            "rejected": service.control.counters.rejected if service.control else 0,
        },
        "watchdog": {
            "healthy": stats.healthy,
            "interval_s": watchdog_interval_s(),
            "last_ping_age_s": round(time.monotonic() - stats.last_watchdog_mono, 3)
            if stats.last_watchdog_mono
            else None,
        },
        "screens": [screen.describe() for screen in service.screens],
    }


def _free_bytes(service: Service) -> int | None:
    """Free bytes on the data folder's disk (None when it cannot be asked)."""
    try:
        if service.writer is not None:
            return int(service.writer.free_bytes())
        return shutil.disk_usage(service.settings.data_dir).free
    except OSError:
        return None


def _snapshot(d: dict[str, int]) -> dict[str, int]:
    """A copy of a dict the loop thread may be adding a key to right now."""
    for _ in range(10):
        try:
            return dict(d)
        except RuntimeError:  # changed size during the copy: try again
            continue
    return {}
