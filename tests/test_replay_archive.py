"""`stemflex replay` over an archive of logs the live daemon wrote (the bundled sessions, copied
into a folder tree): folders, patterns and manifests; a run killed with SIGKILL and started again
gives the uninterrupted run's CSV byte for byte; a Dask LocalCluster (real scheduler, worker
processes) gives the local run's CSV byte for byte, also when a worker is killed mid-run."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from stemflex.daemon.cli import main as cli_main
from stemflex.daemon.replay.journal import journal_dir
from stemflex.daemon.replay.reprocess import group_recordings, replay_many, write_rows_csv
from stemflex.daemon.results.plots_csv import read_rows

DATA = Path(__file__).resolve().parents[1] / "replay_data"
SESSIONS = sorted(DATA.glob("*.mcap"))
CLI = [sys.executable, "-m", "stemflex.daemon.cli"]


DAY_NS = 86_400 * 10**9


def _shifted(src: Path, dst: Path, shift_ns: int) -> Path:
    """``src``'s recorded inputs and metadata, every host time ``shift_ns`` later (another field
    day of the same frames: identical copies would be the same plots, which plots.csv keeps once)."""
    from mcap.writer import Writer
    from stemflex.daemon.log import topics
    from stemflex.daemon.log.reader import McapScan
    from stemflex.drivers.records import RawRecord

    scan = McapScan(src)
    messages = list(scan.messages(["/raw/*", topics.CONTROL.name, topics.GAP.name]))
    with open(dst, "wb") as fh:
        w = Writer(fh)
        w.start(profile=topics.PROFILE, library="test")
        for name, values in scan.metadata.items():
            if name != topics.METADATA_CHANNELS:
                w.add_metadata(name, values)
        ids: dict[int, int] = {}
        for m in messages:
            if m.channel.id not in ids:
                ch = m.channel
                schema = 0
                if ch.schema_encoding:
                    schema = w.register_schema(ch.schema_name, ch.schema_encoding, ch.schema)
                ids[ch.id] = w.register_channel(m.topic, ch.message_encoding, schema, ch.metadata)
            if m.topic.startswith("/raw/"):
                r = RawRecord.decode(m.data)
                mono, wall = r.host_mono_ns + shift_ns, r.host_wall_ns + shift_ns
                data = RawRecord(r.kind, mono, wall, r.data, r.can_id, r.dlc, r.flags).encode()
            else:
                message = topics.decode_json(m.data)
                for key in ("t_mono_ns", "t_wall_ns", "start_mono_ns", "end_mono_ns"):
                    if isinstance(message.get(key), int):
                        message[key] += shift_ns
                data = topics.encode_json(message)
            w.add_message(ids[m.channel.id], m.log_time_ns + shift_ns, data, m.publish_time_ns + shift_ns)
        w.finish()
    return dst


def _archive(root: Path, days: int) -> list[Path]:
    """The bundled sessions (day 0) and ``days - 1`` later days of them, in day folders."""
    files = []
    for k in range(days):
        day = root / f"day-{k:02d}" / "cart-1"
        day.mkdir(parents=True)
        for s in SESSIONS:
            dst = day / s.name
            files.append(Path(shutil.copy(s, dst)) if k == 0 else _shifted(s, dst, k * DAY_NS))
    return sorted(files)


def _expected_rows(files: list[Path]) -> int:
    return sum(len(read_rows(DATA / f"{f.stem}.csv")) for f in files)


@pytest.fixture(scope="module")
def archive(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path], bytes]:
    """An archive of 12 live-recorded files and the CSV of an uninterrupted local run of it."""
    root = tmp_path_factory.mktemp("archive")
    files = _archive(root / "logs", 4)
    out = root / "local.csv"
    assert cli_main(["replay", *map(str, files), "--jobs", "1", "-o", str(out), "--no-progress"]) == 0
    data = out.read_bytes()
    assert len(read_rows(out)) == _expected_rows(files)
    # day 0 (the bundled files as recorded) reproduces the live CSVs
    live = [row for s in SESSIONS for row in read_rows(DATA / f"{s.stem}.csv")]
    replayed = read_rows(out)[: len(live)]
    assert [{k: r[k] for k in want} for r, want in zip(replayed, live, strict=True)] == live
    return root, files, data


def test_folders_patterns_and_manifests_name_the_same_archive(archive, tmp_path: Path) -> None:
    root, files, local = archive
    by_folder, by_glob, by_manifest = (tmp_path / f"{n}.csv" for n in ("folder", "glob", "manifest"))
    assert cli_main(["replay", str(root / "logs"), "--jobs", "1", "-o", str(by_folder)]) == 0
    assert cli_main(["replay", str(root / "logs" / "**" / "*.mcap"), "--jobs", "1", "-o", str(by_glob)]) == 0
    manifest = root / "logs" / "manifest.txt"
    manifest.write_text("# the archive\n" + "".join(f"{f.relative_to(root / 'logs')}\n" for f in files))
    assert cli_main(["replay", "--manifest", str(manifest), "--jobs", "1", "-o", str(by_manifest)]) == 0
    assert by_folder.read_bytes() == by_glob.read_bytes() == by_manifest.read_bytes() == local


def test_a_killed_run_resumes_to_the_same_csv(archive, tmp_path: Path, capfd) -> None:
    root, files, local = archive
    out = tmp_path / "resumed.csv"
    journal = journal_dir(out)
    args = ["replay", str(root / "logs"), "--jobs", "1", "-o", str(out), "--no-progress"]
    proc = subprocess.Popen([*CLI, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    committed = 0
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            committed = len(list(journal.glob("*.json"))) if journal.is_dir() else 0
            if committed >= 2:
                break
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert 2 <= committed < len(files), "the run was not interrupted mid-way"
    assert not out.exists()  # the CSV is written only at the end
    assert cli_main(args) == 0
    err = capfd.readouterr().err
    resumed = int(err.split("resuming: ")[1].split(" of ")[0])
    assert committed <= resumed < len(files)
    assert out.read_bytes() == local
    assert not journal.exists()  # removed once the CSV is complete


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, scheduler_port=0
    ) as c, distributed.Client(c) as client:
        yield c, client


def test_a_dask_cluster_gives_the_local_csv_byte_for_byte(archive, cluster, tmp_path: Path) -> None:
    root, _files, local = archive
    c, _client = cluster
    out = tmp_path / "cluster.csv"
    assert cli_main(["replay", str(root / "logs"), "--cluster", c.scheduler_address, "-o", str(out)]) == 0
    assert out.read_bytes() == local


def test_a_worker_killed_mid_run_loses_and_duplicates_no_row(archive, cluster, tmp_path: Path) -> None:
    _root, files, local = archive
    _c, client = cluster
    pids = client.run(os.getpid)  # the worker processes (started by this test's cluster)
    killed: list[int] = []
    finished: list[int] = []

    def done(index: int, _result: object) -> None:
        finished.append(index)
        busy = [w for w, keys in client.processing().items() if keys and w in pids]
        if not killed and busy:  # a worker with a job in hand: kill it, the scheduler reruns the job
            os.kill(pids[busy[0]], signal.SIGKILL)
            killed.append(pids[busy[0]])

    results = replay_many(group_recordings(files), cluster=client, done=done)
    assert killed and sorted(finished) == list(range(len(files)))  # every recording delivered once
    out = tmp_path / "killed.csv"
    write_rows_csv([row for r in results for row in r.rows], out)
    assert len(read_rows(out)) == _expected_rows(files)
    assert out.read_bytes() == local


def test_the_reference_grid_runs_on_the_same_executor(cluster) -> None:
    """`stemflex validate --recompute` maps the reference runs through the executor: on the cluster
    the grid equals the one computed in this process."""
    import numpy as np
    from stemflex.daemon.compute.executor import map_ordered
    from stemflex.solver import validation

    _c, client = cluster
    here = validation.grid_peaks([0.85], [0.15, 0.2], 3, segments=8)
    def on_cluster(fn, runs):
        return map_ordered(fn, runs, cluster=client)

    there = validation.grid_peaks([0.85], [0.15, 0.2], 3, segments=8, map_runs=on_cluster)
    for name in ("fx_peak_hat", "f_peak_hat", "peak_xb_hat", "slip_fx_hat", "in_contact", "folded"):
        assert np.array_equal(getattr(here, name), getattr(there, name), equal_nan=name != "folded"), name


def test_damaged_files_are_summarized_at_the_end(tmp_path: Path, capfd) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    shutil.copy(DATA / "can_session.mcap", logs / "a.mcap")
    data = (DATA / "socem_session.mcap").read_bytes()
    (logs / "b.mcap").write_bytes(data[: len(data) // 2])  # writer killed half-way
    assert cli_main(["replay", str(logs), "--jobs", "1", "-o", str(tmp_path / "out.csv")]) == 7  # damaged
    err = capfd.readouterr().err
    summary = err[err.index("damaged or failed:") :]
    assert summary.startswith("damaged or failed: 1 of 2 recordings")
    assert "b.mcap" in summary and "a.mcap" not in summary and "no footer" in summary
