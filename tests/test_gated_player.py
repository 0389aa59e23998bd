"""The emulators' gated bar: held at each plot's start until released, then the same travel as an
ungated bar, shifted in time; the sample stream (count, rate, device clock) is the same either way.

Expected values come from ``Motion.at`` (the ungated timetable) at the sample times, shifted by where
the release fell; times are on the sample grid (rate 500 Hz, pauses of whole samples), so the shift
is exact up to float rounding (1e-9 mm / N)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from stemflex.drivers.emulators.player import Player, PlayerConfig
from stemflex.drivers.emulators.socem import SOCEM_GARBAGE
from stemflex.drivers.emulators.trace import Motion, PlotRun, Trace

RATE = 500.0
SPEED = 250.0
TRACE = Trace.ramp(length_mm=100.0, peak_n=10.0, stems=4)  # 0.4 s of travel, force 0 at x = 0
RUNS = [PlotRun(TRACE, 1.0), PlotRun(TRACE, 0.5)]  # plot 0 starts at 1.0 s, plot 1 at 1.9 s


def _player(gated: bool, **kw: object) -> Player:
    config = PlayerConfig(rate_hz=RATE, speed_mm_s=SPEED, gated=gated, **kw)  # type: ignore[arg-type]
    return Player(RUNS, config, list(SOCEM_GARBAGE))


def _blocks(player: Player, upto: int, step: int = 7) -> dict[str, np.ndarray]:
    """Samples up to index ``upto`` in ticks of ``step`` samples, as the emulators take them."""
    parts = [player.block(min(i + step, upto)) for i in range(player.next_index, upto, step)]
    return {k: np.concatenate([getattr(b, k) for b in parts]) for k in ("index", "t_s", "device_s",
                                                                        "position_mm", "force_n")}


def test_ungated_player_follows_the_timetable() -> None:
    player = _player(False)
    got = _blocks(player, 1500)
    pos, force = Motion(RUNS, SPEED).at(np.arange(1500) / RATE)
    np.testing.assert_array_equal(got["position_mm"], pos)
    np.testing.assert_array_equal(got["force_n"], force)
    assert player.holding() is None
    with pytest.raises(ValueError, match="gated"):
        player.release()


def test_held_bar_stands_still_while_the_samples_go_on() -> None:
    player = _player(True, force_zero_n=0.7)
    got = _blocks(player, 2000)  # 4 s: far past plot 0's start at 1.0 s
    np.testing.assert_array_equal(got["index"], np.arange(2000))  # every sample, none skipped
    np.testing.assert_allclose(got["t_s"], np.arange(2000) / RATE, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got["device_s"], got["t_s"])  # the device clock runs on
    assert np.all(got["position_mm"] == 0.0)  # held at plot 0's start
    np.testing.assert_allclose(got["force_n"], 0.7, rtol=0, atol=1e-12)  # only the load cell's zero
    assert player.holding() == 0
    with pytest.raises(TimeoutError):
        player.wait_travelled(0, timeout_s=0.05, fraction=0.01)  # held: never travelled


@pytest.mark.parametrize("release_at", [2000, 2001, 2500])
def test_travel_after_release_is_the_ungated_travel_shifted(release_at: int) -> None:
    gated, ungated = _player(True), _player(False)
    _blocks(gated, release_at)
    gated.release()
    got = _blocks(gated, release_at + 1200)  # plot 0, its pause, held at plot 1
    shift = release_at - 500  # plot 0 starts at sample 500 ungated
    want = _blocks(ungated, 500 + 1200)
    n = 200 + 250  # plot 0's travel (200 samples) and the 0.5 s pause after it: as ungated
    np.testing.assert_allclose(got["position_mm"][:n], want["position_mm"][500 : 500 + n], atol=1e-9)
    np.testing.assert_allclose(got["force_n"][:n], want["force_n"][500 : 500 + n], atol=1e-9)
    np.testing.assert_array_equal(got["index"], np.arange(release_at, release_at + 1200))
    held = got["position_mm"][n:]  # from plot 1's start (ungated sample 950, here 950 + shift)
    assert np.all(held == 100.0) and np.all(got["force_n"][n:] == 0.0)
    assert gated.holding() == 1
    assert float(got["t_s"][n]) * RATE == pytest.approx(950 + shift)


def test_a_release_before_the_start_does_not_stop_the_bar() -> None:
    gated, ungated = _player(True), _player(False)
    gated.release()  # armed in the pause before plot 0: the bar does not stop there
    got, want = _blocks(gated, 1200), _blocks(ungated, 1200)
    np.testing.assert_allclose(got["position_mm"][:950], want["position_mm"][:950], atol=1e-9)
    assert np.all(got["position_mm"][950:] == 100.0)  # but it does at plot 1 (not released)
    assert not np.all(want["position_mm"][950:] == 100.0)


def test_wait_travelled_from_another_thread() -> None:
    player = _player(True)
    last: list[float] = []

    def emulate(stop: threading.Event) -> None:  # the emulator's thread: one block per tick
        while not stop.wait(0.002):
            last.append(float(player.block(player.next_index + 1).position_mm[-1]))

    def run() -> tuple[threading.Event, threading.Thread]:
        stop = threading.Event()
        thread = threading.Thread(target=emulate, args=(stop,), daemon=True)
        thread.start()
        return stop, thread

    stop, thread = run()
    assert player.wait_held(60.0) == 0
    with pytest.raises(TimeoutError):
        player.wait_travelled(0, timeout_s=0.1, fraction=0.01)  # held: the bar never gets there
    player.release()
    player.wait_travelled(0, timeout_s=60.0, fraction=0.5)
    stop.set()
    thread.join(5.0)
    assert last[-1] >= 50.0 - 1e-9  # half way (0.2 s of 0.4 s at 250 mm/s) or beyond
    stop, thread = run()
    player.wait_travelled(0, timeout_s=60.0)
    stop.set()
    thread.join(5.0)
    assert last[-1] == pytest.approx(100.0, abs=1e-9)  # at the end (up to the time shift's rounding)
    stop, thread = run()
    assert player.wait_held(60.0) == 1  # and then held at plot 1's start
    stop.set()
    thread.join(5.0)
    assert last[-1] == 100.0
    with pytest.raises(ValueError):
        player.wait_travelled(2, timeout_s=1.0)


def test_a_gated_player_does_not_loop() -> None:
    with pytest.raises(ValueError, match="loop"):
        _player(True, loop=True)
