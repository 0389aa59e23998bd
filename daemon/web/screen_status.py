"""What the operator's screen shows of the daemon: sources, recording, open plot, plan, watchdog, the
warnings that must not be missed and the settings' default of a plot's friction fit, as one JSON
object (``GET /api/status`` and the live stream).

Built from the service's own ``status()`` (the dict `stemflex status --json` prints, kept whole
under ``daemon``) and the acquisition's per-source status. Units: s, bytes, records/s.
"""

from __future__ import annotations

import contextlib
import os
import time
from typing import Any

# the daemon's status fields the screen shows as they are (force now, zero, tare, device)
SCREEN_FIELDS = ("live_force_n", "zero_offset_n", "tare_due", "device_ok", "device_message")


def screen_status(service: Any, rejected_by_source: dict[str, int] | None = None) -> dict[str, Any]:
    status = service.status()
    acquisition = getattr(service, "acquisition", None)
    per_source: dict[str, Any] = {}
    gaps: list[Any] = []
    if acquisition is not None:
        with contextlib.suppress(Exception):
            per_source = acquisition.status()
        with contextlib.suppress(Exception):
            gaps = acquisition.gaps
    now_ns = time.monotonic_ns()
    counts = status.get("sources") or {}
    names = sorted(set(per_source) | set(counts))
    sources = []
    for name in names:
        st = per_source.get(name, {})
        last = next((g for g in reversed(gaps) if g.source_name == name), None)
        sources.append(
            {
                "name": name,
                "connected": bool(st.get("connected", name in counts)),
                "records": int((counts.get(name) or {}).get("records", 0)),
                "rate_hz": float((counts.get(name) or {}).get("rate_hz", 0.0)),
                "rejected": int((rejected_by_source or {}).get(name, 0)),
                "losses": int(st.get("losses", 0) or 0),
                "dropped": int(st.get("dropped", 0) or 0),
                "last_error": st.get("last_error"),
                "last_gap": None
                if last is None
                else {
                    "reason": last.reason,
                    "seconds": round((last.end_mono_ns - last.start_mono_ns) / 1e9, 3)
                    if last.end_mono_ns
                    else None,
                    "ago_s": round((now_ns - (last.end_mono_ns or last.start_mono_ns)) / 1e9, 1),
                },
            }
        )
    recording = dict(status.get("recording") or {})
    recording["size_bytes"] = None
    if recording.get("file"):
        with contextlib.suppress(OSError):
            recording["size_bytes"] = os.stat(recording["file"]).st_size
    pipeline = status.get("pipeline") or {}
    plot = pipeline.get("plot")
    open_plot = None
    if plot:
        open_plot = {
            "plot_id": plot.get("plot_id"),
            "elapsed_s": round((now_ns - int(plot.get("start_mono_ns") or now_ns)) / 1e9, 2),
            "start_wall_ns": plot.get("start_wall_ns"),
            "force_samples": plot.get("force_samples"),
            "geometry": {k: plot.get(k) for k in ("length_mm", "height_mm", "spacing_mm", "beams")},
        }
    plan = status.get("plan")
    if plan:
        plan = {**plan, "current": open_plot["plot_id"] if open_plot else None}
    return {
        "state": status.get("state"),
        "uptime_s": status.get("uptime_s"),
        "sources": sources,
        "recording": recording,
        "disk_free_bytes": status.get("disk_free_bytes"),
        "disk_low": bool(status.get("disk_low")),
        "open_plot": open_plot,
        "plan": plan,
        "last_result": status.get("last_result"),
        "plots_written": status.get("plots_written"),
        "watchdog": {
            "healthy": bool(status.get("healthy")),
            "problem": status.get("health_problem"),
            **(status.get("watchdog") or {}),
        },
        **{key: status.get(key) for key in SCREEN_FIELDS},
        # plots.bar_friction_fit: what a plot start without its own bar_friction_fit does (the start
        # form's box shows it)
        "bar_friction_fit_default": bool(service.settings.plots.bar_friction_fit),
        "warnings": warnings(status, sources, recording),
        "daemon": status,
    }


def warnings(status: dict[str, Any], sources: list[dict[str, Any]], recording: dict[str, Any]) -> list[str]:
    """Plain sentences, most serious first; an empty list when all is well."""
    out = []
    if recording.get("file") is not None and not recording.get("healthy", True):
        out.append(f"RECORDING STOPPED: {recording.get('stop_reason') or 'unknown reason'}")
    for src in sources:
        if not src["connected"]:
            out.append(f"SOURCE LOST: {src['name']} is not connected (reopening)")
    free = status.get("disk_free_bytes")
    if status.get("disk_low") and free is not None:
        out.append(f"DISK LOW: {free / 1e9:.2f} GB free")
    if status.get("plots_pending"):
        out.append(f"{status['plots_pending']} plots NOT written to plots.csv yet: {status.get('csv_error')}")
    if status.get("device_ok") is False:
        out.append(f"NO DEVICE: {status.get('device_message')}")
    if not (status.get("watchdog") or {}).get("healthy", status.get("healthy", True)):
        out.append(f"UNHEALTHY (no watchdog ping): {status.get('health_problem')}")
    if status.get("tare_due"):
        out.append(f"TARE DUE: the bar stood at {status.get('zero_offset_n'):+.2f} N free of stems")
    if status.get("pipeline_errors"):
        out.append(f"{status['pipeline_errors']} processing errors (see the journal)")
    return out
