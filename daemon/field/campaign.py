"""A whole virtual field in one folder: design -> reference traces (cached) -> live recordings ->
scores. The folder holds ``field.json`` (the plots, their truth, the sessions' sensors), ``traces/``
(the cache), ``sessions/`` (each session's MCAP log and live plots.csv), ``replays/`` (the scored
replays) and ``scores.json``."""

from __future__ import annotations

import json
from collections.abc import Callable
from concurrent.futures import Executor
from pathlib import Path

from stemflex.daemon.field.design import FieldSpec, Session, make_field, sessions_from_json, sessions_to_json
from stemflex.daemon.field.live import Recording, record_session
from stemflex.daemon.field.score import METHODS, Method, MethodScore, score_field, table
from stemflex.daemon.field.traces import DEFAULT_SEGMENTS, DEFAULT_STEP_MM, field_traces


def make(
    folder: Path,
    plots: int,
    seed: int,
    *,
    per_session: int = 25,
    workers: int = 2,
    segments: int = DEFAULT_SEGMENTS,
    step_mm: float = DEFAULT_STEP_MM,
    spec: FieldSpec | None = None,
    executor: Executor | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[Recording]:
    """Design the field, compute (or reuse) its traces and record every session through the live path.

    A session whose recording is already in the folder is not recorded again."""
    folder.mkdir(parents=True, exist_ok=True)
    sessions = make_field(plots, seed, per_session=per_session, spec=spec or FieldSpec())
    meta = {"seed": seed, "plots": plots, "segments": segments, "step_mm": step_mm}
    meta.update(sessions_to_json(sessions))
    (folder / "field.json").write_text(json.dumps(meta, indent=1))
    all_plots = [p for s in sessions for p in s.plots]
    traces = field_traces(
        all_plots, folder / "traces", workers=workers, segments=segments, step_mm=step_mm,
        executor=executor, progress=progress,
    )  # fmt: skip
    out = []
    for s in sessions:
        mcap = folder / "sessions" / f"{s.name}.mcap"
        csv = folder / "sessions" / f"{s.name}.plots.csv"
        if mcap.exists() and csv.exists():
            out.append(Recording(s.name, mcap, csv))
            continue
        if progress is not None:
            progress(f"recording {s.name}: {len(s.plots)} plots through the live daemon")
        out.append(record_session(s, traces, folder / "sessions"))
    return out


def load_sessions(folder: Path) -> list[Session]:
    return sessions_from_json(json.loads((folder / "field.json").read_text()))


def score(
    folder: Path, methods: tuple[Method, ...] = METHODS
) -> tuple[list[MethodScore], dict[str, float], str]:
    """Replay the folder's recordings with every method; (scores, truth, markdown table)."""
    sessions = load_sessions(folder)
    plots = [p for s in sessions for p in s.plots]
    mcaps = [folder / "sessions" / f"{s.name}.mcap" for s in sessions]
    csvs = [folder / "sessions" / f"{s.name}.plots.csv" for s in sessions]
    missing = [str(p) for p in mcaps + csvs if not p.exists()]
    if missing:
        raise FileNotFoundError(f"not recorded yet: {', '.join(missing)} (run `stemflex field make` first)")
    scores = score_field(plots, mcaps, csvs, folder / "replays", methods)
    truth = {p.plot_id: p.truth_ei_nmm2 for p in plots}
    text = table(scores, truth)
    summary = {
        s.method.name: {"unavailable": s.unavailable} if s.unavailable else s.figures(truth) for s in scores
    }
    per_plot = {s.method.name: s.ei for s in scores}
    record = {"figures": summary, "ei": per_plot, "truth": truth}
    (folder / "scores.json").write_text(json.dumps(record, indent=1))
    return scores, truth, text
