"""The control socket: JSON lines over a real Unix socket, permissions, stale sockets, bad requests."""

from __future__ import annotations

import json
import os
import socket
import stat
import threading
from pathlib import Path
from typing import Any

import pytest
from stemflex.daemon.service.control_socket import ControlError, ControlServer, request


def _handler(req: dict[str, Any]) -> dict[str, Any]:
    if req["cmd"] == "plot_end":
        raise ValueError("no plot is open")
    if req["cmd"] == "tare":
        raise RuntimeError("boom")
    return {"echo": req}


@pytest.fixture
def server(tmp_path: Path):
    srv = ControlServer(_handler, tmp_path / "run" / "control.sock", mode=0o600)
    srv.start()
    yield srv
    srv.close()


def test_request_reply_and_owner_only_mode(server: ControlServer) -> None:
    assert stat.S_IMODE(server.socket_path.stat().st_mode) == 0o600
    result = request(server.socket_path, "plot_start", plot_id="A1", overrides={"length_mm": 190.0})
    assert result == {
        "echo": {"cmd": "plot_start", "plot_id": "A1", "overrides": {"length_mm": 190.0}, "extra": {}}
    }


def test_refusal_and_internal_error_become_error_replies(server: ControlServer) -> None:
    with pytest.raises(ControlError, match="no plot is open"):
        request(server.socket_path, "plot_end")
    with pytest.raises(ControlError, match="internal error: RuntimeError: boom"):
        request(server.socket_path, "tare")
    # the server still answers after both
    assert request(server.socket_path, "status") == {"echo": {"cmd": "status"}}
    assert server.counters.errors == {"refused": 1, "internal_error": 1}


def test_garbage_lines_are_counted_and_answered_on_one_connection(server: ControlServer) -> None:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(2.0)
        s.connect(str(server.socket_path))
        f = s.makefile("rwb")
        for line in (b"not json\n", b"[1,2]\n", b'{"cmd":"reboot"}\n', b'{"cmd":"status"}\n'):
            f.write(line)
            f.flush()
        replies = [json.loads(f.readline()) for _ in range(4)]
    assert [r["ok"] for r in replies] == [False, False, False, True]
    assert "unknown command 'reboot'" in replies[2]["error"]
    assert server.counters.errors == {"not_json": 1, "not_object": 1, "unknown_command": 1}


def test_over_long_line_is_refused_and_connection_closed(server: ControlServer) -> None:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(2.0)
        s.connect(str(server.socket_path))
        s.sendall(b"x" * (70 * 1024))
        reply = json.loads(s.makefile("rb").readline())
    assert not reply["ok"] and "longer than" in reply["error"]


def test_concurrent_clients(server: ControlServer) -> None:
    results: list[dict[str, Any]] = []
    lock = threading.Lock()

    def one(i: int) -> None:
        r = request(server.socket_path, "plot_start", plot_id=f"P{i}")
        with lock:
            results.append(r)

    threads = [threading.Thread(target=one, args=(i,)) for i in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(int(r["echo"]["plot_id"][1:]) for r in results) == list(range(16))


def test_stale_socket_is_replaced_live_one_refused(tmp_path: Path) -> None:
    path = tmp_path / "control.sock"
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(path))
    stale.close()  # file left behind, nobody listening: what a kill -9 leaves
    with ControlServer(_handler, path, mode=0o660) as srv:
        assert stat.S_IMODE(path.stat().st_mode) == 0o660
        with pytest.raises(ControlError, match="already listening"):
            ControlServer(_handler, path).start()
        assert request(path, "status")["echo"] == {"cmd": "status"}
        assert srv.counters.requests == 1
    assert not path.exists()


def test_regular_file_in_the_way_is_not_deleted(tmp_path: Path) -> None:
    path = tmp_path / "control.sock"
    path.write_text("precious")
    with pytest.raises(ControlError, match="not a socket"):
        ControlServer(_handler, path).start()
    assert path.read_text() == "precious"


def test_world_accessible_mode_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ControlError, match="every user"):
        ControlServer(_handler, tmp_path / "c.sock", mode=0o666)


def test_client_errors_are_clear(tmp_path: Path) -> None:
    with pytest.raises(ControlError, match="is `stemflex run` running"):
        request(tmp_path / "none.sock", "status")
    with pytest.raises(ControlError, match="tcp://HOST:PORT"):
        request("tcp://nohost", "status")


def test_tcp_listener_only_on_request_and_on_localhost(tmp_path: Path) -> None:
    with ControlServer(_handler, tmp_path / "c.sock", tcp_address=("127.0.0.1", 0)) as srv:
        assert srv.tcp_address is not None
        host, port = srv.tcp_address
        assert host == "127.0.0.1"
        assert request(f"tcp://127.0.0.1:{port}", "status") == {"echo": {"cmd": "status"}}
    with ControlServer(_handler, tmp_path / "d.sock") as srv:
        assert srv.tcp_address is None
        assert len(srv._servers) == 1


def test_umask_restored_after_bind(tmp_path: Path) -> None:
    before = os.umask(0o022)
    os.umask(before)
    with ControlServer(_handler, tmp_path / "c.sock"):
        now = os.umask(0o022)
        os.umask(now)
    assert now == before
