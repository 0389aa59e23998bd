"""A technician's mistakes never give a silent wrong number, through the live daemon (`stemflex run`
as a subprocess against the emulated SOCEM on a pty, commands by the CLI and the web API):

- a forgotten tare: the load cell's zero drifts, the daemon reads the bar's free-bar force before
  each plot's first motion, reports it (status, CSV) and subtracts it: EI stays within 1 % of the
  truth (or the plot is flagged); the same log replayed without the correction is off by more;
- geometry in cm or h > l refused at the start, with the likely unit named;
- one plot id, one row: a double tap and a second start are refused, a re-measure is named;
- no device: not healthy, plot start and tare refused with what to check;
- the stems' masses and the bar's friction reach the CSV.

EI tolerance: the traces are the closed form's own (`force_curve`, known EI), solved by the model
that drew them; with the noise of 0.02 N and the SOCEM's 0.01 in steps the e2e tests bound the EI
error well below 1 % for this geometry (tests/test_e2e_daemon.py), so 1 % is what a zero left in
the trace may add before the plot must be flagged.
"""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from daemon_harness import CLI, Daemon
from gated_drive import HUNG_S, daemon_status, travel, wait_held
from stemflex.daemon.results.plots_csv import read_rows
from stemflex.drivers.emulators.player import PlayerConfig
from stemflex.drivers.emulators.trace import PlotRun, Trace
from stemflex.solver.curve import force_curve

L, H, S, STEMS, EI = 180.0, 160.0, 25.0, 8, 2.0e5
NOISE_N, RATE_HZ, SPEED_MM_S = 0.02, 500.0, 200.0
RESOLUTION_MM = 0.254  # the SOCEM prints 0.01 in
SETTINGS = (
    f"[plots]\nlength_mm = {L}\nheight_mm = {H}\nspacing_mm = {S}\nidle_end_s = 0\n"
    '[solver]\nmodel = "prbm"\n'
)
# the case: zero 2.0 N drifting 0.01 N/s, 6 plots, no tare (the bar stood at 0.82 N before
# the last plot, 85 s after the start)
ZERO_N, DRIFT_N_PER_S, PLOTS = 2.0, 0.01, 6
HOLD_S = 7.0  # the bar stands this long at each plot's start (the drift goes on)


def _trace() -> Trace:
    return Trace.from_curve(force_curve(L, H, S, STEMS, EI))


def _daemon(tmp: Path, port: str, *extra: str) -> Daemon:
    (tmp / "stemflex.toml").write_text(SETTINGS)
    return Daemon(tmp, ["--config", str(tmp / "stemflex.toml"), "--profile", "socem", "--port", port, *extra])


def test_forgotten_tare_drift_is_measured_reported_and_corrected(tmp_path: Path) -> None:
    from stemflex.drivers.emulators.socem import SocemEmulator

    runs = [PlotRun(_trace(), pause_before_s=0.5) for _ in range(PLOTS)]
    config = PlayerConfig(rate_hz=RATE_HZ, speed_mm_s=SPEED_MM_S, noise_n=NOISE_N, seed=5, gated=True,
                          force_zero_n=ZERO_N, force_drift_n_per_s=DRIFT_N_PER_S)  # fmt: skip
    emulator = SocemEmulator(runs, config)
    port = emulator.start()
    statuses = []
    try:
        with _daemon(tmp_path, port) as daemon:
            daemon.start()
            for k in range(PLOTS):
                wait_held(daemon.socket, emulator, k, RESOLUTION_MM)
                time.sleep(HOLD_S)  # the operator chats; nobody tares
                idle = daemon_status(daemon.socket)  # no plot open: the force is shown all the same
                assert idle["pipeline"]["plot"] is None and idle["live_force_n"] is not None
                statuses.append(idle)
                daemon.cli("plot", "start", f"D-{k + 1}", "--beams", str(STEMS))
                travel(daemon.socket, emulator, k, RESOLUTION_MM)
                daemon.cli("plot", "end")
            last = daemon_status(daemon.socket)
            text = daemon.cli("status").stdout
            rc, _ = daemon.terminate(timeout_s=HUNG_S)
            assert rc == 0, daemon.output()
    finally:
        emulator.stop()
    rows = read_rows(daemon.data_dir / "plots.csv")
    assert [r["plot_id"] for r in rows] == [f"D-{k + 1}" for k in range(PLOTS)]
    zeros = np.array([float(r["zero_offset_n"]) for r in rows])
    # the zero grows by the drift between two plots' stands (their starts, seconds apart in the CSV)
    starts = np.array([np.datetime64(r["start_time"].rstrip("Z")) for r in rows]).astype("datetime64[ms]")
    dt_s = np.diff(starts).astype(float) / 1e3
    assert np.allclose(np.diff(zeros), DRIFT_N_PER_S * dt_s, rtol=0.15, atol=0.02), (zeros, dt_s)
    # the drift the stands span (on a busy machine they are longer apart: the zero grows further)
    assert zeros[-1] > zeros[0] + 0.8 * DRIFT_N_PER_S * dt_s.sum() - 0.02
    # the live force before each plot is the zero of the plot then started (same stand, N)
    live = np.array([s["live_force_n"] for s in statuses])
    assert np.allclose(live, zeros, atol=5 * NOISE_N + DRIFT_N_PER_S * 1.0)
    assert [s["tare_due"] for s in statuses][-1] is True and last["tare_due"] is True
    assert last["zero_offset_n"] == pytest.approx(zeros[-1], abs=1e-3)
    assert "TARE DUE" in text and "free of stems" in text
    for r in rows:
        error = abs(float(r["ei_n_mm2"]) / EI - 1)
        assert error <= 0.01 or r["flags"], r
    assert max(abs(float(r["ei_n_mm2"]) / EI - 1) for r in rows) <= 0.01
    # the same log without the correction: the error the forgotten tare made
    (log_file,) = sorted(daemon.data_dir.glob("*.mcap"))
    out = tmp_path / "uncorrected.csv"
    proc = subprocess.run([*CLI, "replay", str(log_file), "-o", str(out), "--no-progress",
                           "--set", "plots.zero_correct=false"], capture_output=True, text=True,
                          timeout=HUNG_S)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    raw = [abs(float(r["ei_n_mm2"]) / EI - 1) for r in read_rows(out)]
    # a zero z under peaks of about Fx: EI some z / Fx high at least (0.5-0.8 N under ~16 N: 3-6 %)
    assert raw[-1] > 0.5 * zeros[-1] / float(rows[-1]["fx_peak_n"]), raw
    print("EI error, corrected:", [round(abs(float(r["ei_n_mm2"]) / EI - 1) * 100, 2) for r in rows],
          "uncorrected:", [round(e * 100, 2) for e in raw], "zero N:", np.round(zeros, 3).tolist())


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory):
    """A daemon on an emulated SOCEM that keeps printing (its bar plays a ramp over and over), with
    the web API, for the refusals: none of them needs a real plot."""
    from stemflex.drivers.emulators.socem import SocemEmulator

    tmp = tmp_path_factory.mktemp("technician")
    emulator = SocemEmulator([PlotRun(Trace.ramp(300.0, 10.0, 6), 0.2)],
                             PlayerConfig(rate_hz=RATE_HZ, loop=True))  # fmt: skip
    port = emulator.start()
    daemon = _daemon(tmp, port, "--web", "127.0.0.1:0")
    daemon.extra_env = {"STEMFLEX_CONTROL__TOKEN": "token-of-the-technician-7"}
    try:
        daemon.start()
        screens = {s["kind"]: s for s in json.loads(daemon.cli("status", "--json").stdout)["screens"]}
        yield daemon, screens["web"]["url"].rstrip("/")
        rc, _ = daemon.terminate(timeout_s=HUNG_S)
        assert rc == 0, daemon.output()
    finally:
        if daemon.proc is not None and daemon.proc.poll() is None:
            daemon.proc.kill()
        emulator.stop()


def test_geometry_in_cm_and_h_above_l_are_refused_at_the_start(live) -> None:
    daemon, _ = live
    cm = daemon.cli("plot", "start", "C-1", "--length", "18", "--height", "16.5", "--spacing", "2.49",
                    check=False)  # fmt: skip
    assert cm.returncode != 0 and "length 18 mm: was it cm?" in cm.stderr, cm.stderr
    spacing = daemon.cli("plot", "start", "C-1", "--spacing", "2.49", check=False)
    assert spacing.returncode != 0 and "spacing 2.49 mm: was it cm?" in spacing.stderr, spacing.stderr
    high = daemon.cli("plot", "start", "C-2", "--length", "180", "--height", "190", check=False)
    assert high.returncode != 0 and "bar height 190 mm is not below the stem length 180 mm" in high.stderr
    status = daemon_status(daemon.socket)
    assert status["pipeline"]["plot"] is None  # nothing was started
    assert not any(r["plot_id"].startswith("C-") for r in read_rows(daemon.data_dir / "plots.csv"))


def test_one_plot_id_one_row_unless_a_named_remeasure(live) -> None:
    daemon, url = live
    auth = {"Authorization": "Bearer token-of-the-technician-7"}
    with httpx.Client(timeout=HUNG_S) as http:
        first = http.post(f"{url}/api/plot/start", json={"plot_id": "D-1"}, headers=auth)
        second = http.post(f"{url}/api/plot/start", json={"plot_id": "D-1"}, headers=auth)  # double tap
        assert first.status_code == 200, first.text
        assert second.status_code == 400 and "already open" in second.json()["error"], second.text
        assert http.post(f"{url}/api/plot/end", json={}, headers=auth).status_code == 200
        again = http.post(f"{url}/api/plot/start", json={"plot_id": "D-1"}, headers=auth)
        assert again.status_code == 400 and "measured already" in again.json()["error"], again.text
    daemon.cli("plot", "start", "Z-1")
    twice = daemon.cli("plot", "start", "Z-1", check=False)
    assert twice.returncode != 0 and "already open" in twice.stderr
    daemon.cli("plot", "end")
    refused = daemon.cli("plot", "start", "Z-1", check=False)
    assert refused.returncode != 0 and "--remeasure" in refused.stderr
    assert "(attempt 2)" in daemon.cli("plot", "start", "Z-1", "--remeasure").stdout
    daemon.cli("plot", "end")
    rows = [r for r in read_rows(daemon.data_dir / "plots.csv") if r["plot_id"] in ("D-1", "Z-1")]
    assert [(r["plot_id"], r["attempt"]) for r in rows] == [("D-1", "1"), ("Z-1", "1"), ("Z-1", "2")]


def test_masses_and_friction_given_at_the_start_reach_the_csv(live) -> None:
    daemon, url = live
    daemon.cli("plot", "start", "M-1", "--head-mass-g", "2.4", "--stem-mass-g", "1.1",
               "--bar-friction", "0.2")  # fmt: skip
    daemon.cli("plot", "end")
    auth = {"Authorization": "Bearer token-of-the-technician-7"}
    reply = httpx.post(f"{url}/api/plot/start", json={"plot_id": "M-2", "head_mass_g": 3.5}, headers=auth,
                       timeout=HUNG_S)  # fmt: skip
    assert reply.status_code == 200, reply.text
    bad = daemon.cli("plot", "start", "M-3", "--bar-friction", "-1", check=False)
    assert bad.returncode != 0 and "bar_friction must be a finite number in [0, 2]" in bad.stderr
    daemon.cli("plot", "end")
    rows = {r["plot_id"]: r for r in read_rows(daemon.data_dir / "plots.csv")}
    m1, m2 = rows["M-1"], rows["M-2"]
    assert (m1["head_mass_g"], m1["stem_mass_g"], m1["bar_friction"]) == ("2.400", "1.100", "0.200")
    assert (m2["head_mass_g"], m2["stem_mass_g"], m2["bar_friction"]) == ("3.500", "0.000", "0.000")
    assert rows["D-1"]["head_mass_g"] == "0.000"  # the settings' default: today's results


def _logged_starts(daemon: Daemon, ids: set[str]) -> dict[str, dict[str, float | int]]:
    """The overrides of the plot starts of ``ids`` as the daemon's log holds them (raw first: what a
    replay applies), once they are all in a flushed chunk."""
    from stemflex.daemon.log.control_events import ControlEvent
    from stemflex.daemon.log.inputs import read_inputs

    deadline = time.monotonic() + HUNG_S
    while True:
        found: dict[str, dict[str, float | int]] = {}
        for path in sorted(daemon.data_dir.glob("*.mcap")):
            for item in read_inputs(path):
                event = item.payload
                if isinstance(event, ControlEvent) and event.kind == "plot_start" and event.plot_id in ids:
                    found[str(event.plot_id)] = dict(event.overrides)
        if set(found) == ids:
            return found
        assert time.monotonic() < deadline, f"plot starts not logged: {sorted(ids - set(found))}"
        time.sleep(0.2)


def test_the_friction_fit_asked_at_a_start_is_logged_with_that_plot_only(live) -> None:
    daemon, _ = live
    for pid, option in (("F-1", "--bar-friction-fit"), ("F-2", "--no-bar-friction-fit"), ("F-3", None)):
        daemon.cli("plot", "start", pid, *([option] if option else []))
        daemon.cli("plot", "end")
    starts = _logged_starts(daemon, {"F-1", "F-2", "F-3"})
    assert starts["F-1"].get("bar_friction_fit") == 1 and starts["F-2"].get("bar_friction_fit") == 0
    assert "bar_friction_fit" not in starts["F-3"]  # not given: plots.bar_friction_fit applies


def test_status_shows_the_force_and_a_device_that_works(live) -> None:
    daemon, url = live
    status = daemon_status(daemon.socket)
    assert status["device_ok"] is True and status["device_message"] == ""
    assert isinstance(status["live_force_n"], float)
    auth = {"Authorization": "Bearer token-of-the-technician-7"}
    screen = httpx.get(f"{url}/api/status", headers=auth, timeout=HUNG_S).json()
    for key in ("live_force_n", "zero_offset_n", "tare_due", "device_ok", "device_message"):
        assert key in screen, key


def test_no_device_is_not_healthy_and_refuses_plots_and_tares(tmp_path: Path) -> None:
    missing = str(tmp_path / "ttyUSB-unplugged")
    with _daemon(tmp_path, missing) as daemon:
        daemon.start()
        status = daemon_status(daemon.socket)
        assert status["device_ok"] is False and status["healthy"] is False
        assert missing in status["device_message"] and "plugged in" in status["device_message"]
        assert "stemflex ports" in status["device_message"]
        for args in (("plot", "start", "N-1"), ("tare",)):
            proc = daemon.cli(*args, check=False)
            assert proc.returncode != 0 and "plugged in" in proc.stderr, proc.stderr
            assert "Errno" not in proc.stderr  # the driver's own words stay in the journal
        assert "NOT READY" in daemon.cli("status").stdout
        rc, _ = daemon.terminate(timeout_s=HUNG_S)
        assert rc == 0
    assert read_rows(daemon.data_dir / "plots.csv") == []


def test_ports_lists_serial_ports_and_can_interfaces() -> None:
    proc = subprocess.run([*CLI, "ports", "--json"], capture_output=True, text=True, timeout=HUNG_S)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert isinstance(report["serial"], list)
    for port in report["serial"]:
        assert port["device"].startswith("/dev/") and set(port) >= {"usb_id", "description"}
    assert {"interface": "virtual"}.items() <= next(
        (c for c in report["can"] if c["interface"] == "virtual"), {}
    ).items()  # python-can's own virtual bus is always there
