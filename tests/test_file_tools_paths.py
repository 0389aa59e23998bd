"""The file tools (info, replay, recover, export, figure) on paths that are not a good log: each kind
gets its own message and exit status (docs/bounds.md), and recover never rewrites what is not MCAP."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from stemflex.daemon.cli import main as cli_main

SESSION = Path(__file__).resolve().parents[1] / "replay_data" / "socem_session.mcap"

TOOLS = {
    "info": lambda p, tmp: ["info", str(p)],
    "replay": lambda p, tmp: ["replay", str(p), "-o", str(tmp / "out.csv"), "--no-progress"],
    "recover": lambda p, tmp: ["recover", str(p)],
    "recover --discard-damaged": lambda p, tmp: ["recover", "--discard-damaged", str(p)],
    "export": lambda p, tmp: ["export", str(p), "--plots", str(tmp / "out.csv")],
    "figure": lambda p, tmp: ["figure", str(p), "--plot", "P1", "-o", str(tmp / "f.png")],
}
KINDS = {  # kind -> (make the path, exit status, words of the message)
    "missing": (lambda d: d / "nope.mcap", 3, "no such file"),
    "directory": (lambda d: _mkdir(d / "logs.mcap"), 4, "is a folder, not an MCAP log"),
    "zero-byte": (lambda d: _write(d / "empty.mcap", b""), 5, "is empty (0 bytes)"),
    "random": (lambda d: _write(d / "random.mcap", os.urandom(4096)), 6, "not an MCAP log"),
    "text": (lambda d: _write(d / "notes.txt", b"field notes\nplot 1 ok\n"), 6, "looks like text"),
    "short": (lambda d: _write(d / "short.mcap", b"\x89MCA"), 6, "not an MCAP log"),
}


def _mkdir(path: Path) -> Path:
    path.mkdir()
    return path


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("kind", list(KINDS))
@pytest.mark.parametrize("tool", list(TOOLS))
def test_each_bad_path_has_its_own_exit_status_and_is_left_untouched(tmp_path, capsys, tool, kind) -> None:
    make, status, words = KINDS[kind]
    if tool == "replay" and kind == "directory":  # replay reads a folder as an archive: this one is empty
        words = "no .mcap file in the folder"
    path = make(tmp_path)
    before = path.read_bytes() if path.is_file() else None
    assert cli_main(TOOLS[tool](path, tmp_path)) == status
    err = capsys.readouterr().err
    assert words in err and err.startswith(f"stemflex {tool.split()[0]}: error: ")
    if before is not None:
        assert path.read_bytes() == before  # recover too: a file that is not MCAP is not replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([path.name] if path.exists() else [])


def test_a_truncated_log_is_worked_on_and_reported_damaged(tmp_path, capsys) -> None:
    data = SESSION.read_bytes()
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[: len(data) * 3 // 5])
    assert cli_main(["info", str(torn)]) == 7
    captured = capsys.readouterr()
    assert "NO FOOTER" in captured.out and "is damaged or truncated" in captured.err
    assert cli_main(["export", str(torn), "--plots", str(tmp_path / "p.csv")]) == 7
    assert (tmp_path / "p.csv").read_text().startswith("plot_id,")
    assert cli_main(["replay", str(torn), "-o", str(tmp_path / "r.csv"), "--no-progress"]) == 7
    assert "damaged" in capsys.readouterr().err
    assert cli_main(["recover", str(torn)]) == 0  # repairing a truncated log is recover's job
    assert cli_main(["info", str(torn)]) == 0


def test_replay_overrides_and_realtime_refusals_are_messages(tmp_path, capsys) -> None:
    log = tmp_path / "s.mcap"
    shutil.copy(SESSION, log)
    out = tmp_path / "out.csv"
    assert cli_main(["replay", str(log), "--override", "S1:beams=nan", "-o", str(out)]) == 2
    assert "--override.beams must be a whole number of stems" in capsys.readouterr().err
    assert cli_main(["replay", str(log), "--override", "S1:beams=1000000000", "-o", str(out)]) == 2
    assert "within 1..1000 stems" in capsys.readouterr().err
    assert cli_main(["replay", str(log), "--override", "NOPE:beams=6", "-o", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--override for plots not in the log: NOPE" in err and "no CSV was written" in err
    assert not out.exists()
    text = _write(tmp_path / "text.mcap", b"hello\n")
    assert cli_main(["replay", str(text), "--realtime", "--data-dir", str(tmp_path / "d")]) == 6
    assert "not an MCAP log" in capsys.readouterr().err
