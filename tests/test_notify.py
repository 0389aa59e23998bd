"""sd_notify datagrams reach a real socket the test binds, path and abstract; failures never raise."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
from stemflex.daemon.service.notify import Notifier, watchdog_interval_s


@pytest.fixture
def notify_socket(tmp_path: Path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    path = tmp_path / "notify.sock"
    sock.bind(str(path))
    sock.settimeout(2.0)
    yield str(path), sock
    sock.close()


def test_ready_status_watchdog_stopping_arrive_as_systemd_reads_them(notify_socket) -> None:
    path, sock = notify_socket
    n = Notifier(path)
    assert n.enabled
    assert n.ready("devices open")
    assert sock.recv(4096) == b"READY=1\nSTATUS=devices open"
    assert n.watchdog()
    assert sock.recv(4096) == b"WATCHDOG=1"
    assert n.status("plot A1\nrunning")  # a newline would start a new KEY=value line
    assert sock.recv(4096) == b"STATUS=plot A1 running"
    assert n.stopping()
    assert sock.recv(4096) == b"STOPPING=1"
    assert n.sent == 4
    n.close()


def test_abstract_socket_address() -> None:
    name = f"stemflex-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    sock.settimeout(2.0)
    try:
        assert Notifier("@" + name).ready()
        assert sock.recv(4096) == b"READY=1"
    finally:
        sock.close()


def test_without_notify_socket_everything_is_a_no_op(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    n = Notifier()
    assert not n.enabled
    assert n.ready() is False


def test_vanished_socket_is_counted_not_raised(tmp_path: Path) -> None:
    n = Notifier(str(tmp_path / "gone.sock"))
    assert n.watchdog() is False
    assert n.failed == 1


def test_relative_address_is_ignored() -> None:
    assert not Notifier("relative/path").enabled


def test_watchdog_interval_from_environment() -> None:
    assert watchdog_interval_s({"WATCHDOG_USEC": "3000000"}) == 3.0
    assert watchdog_interval_s({}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "junk"}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "0"}) is None
    # meant for another process: not ours to answer
    assert watchdog_interval_s({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"}, pid=4242) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "4242"}, pid=4242) == 1.0
