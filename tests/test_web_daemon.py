"""The operator's page and the Foxglove live server, against `stemflex run` as a subprocess.

One daemon for the module: the SOCEM emulator on a pty plays the plots; the daemon serves the web
page (`--web 127.0.0.1:0`, a bearer token from STEMFLEX_CONTROL__TOKEN) and the Foxglove server.
Plot W1 is driven through the HTTP API (httpx: a real client on a real socket), W2 by clicking in
headless Chromium (Debian's `chromium` + `chromedriver`, driven by Selenium), W3 twice through the
API with its bar friction fitted (the page's card read in Chromium), W4 started in Chromium with the
start form's friction fit box ticked (and its what-next line read). What the API and the page show
is checked against what the daemon wrote to plots.csv, read directly from the file.

The emulator plays the large-deflection reference's trace of an 8-stem row (tests/data/, made with
`stemflex simulate --length 180 --height 160 --spacing 25 --beams 8 --ei 200000`; where a slip drops at one x
the second point is moved 0.001 mm on, as the emulator wants strictly increasing travel) with noise. The
checks are of what the screen shows and which controls it takes, against plots.csv.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from daemon_harness import Daemon, stop_both
from gated_drive import HUNG_S, device_position_mm, plot_end_mm, travel, wait_daemon_sees, wait_held
from stemflex.daemon.results.plots_csv import read_rows
from stemflex.daemon.service.control_socket import ControlError, request
from stemflex.drivers.emulators.player import PlayerConfig
from stemflex.drivers.emulators.trace import PlotRun, Trace
from web_page import BROWSER_ZONE, VIEWS, close_page, open_page, screens_folder, shot, view, wait_for

REFERENCE_TRACE = Path(__file__).parent / "data" / "reference_row_l180_h160_s25_t8_ei2e5.csv"
TOKEN = "field-cart-7f3a-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
SPEED_MM_S, RATE_HZ = 120.0, 1000.0
GEOMETRY = {"length_mm": 180.0, "height_mm": 160.0, "spacing_mm": 25.0, "beams": 8}
PAUSE_S, PLOTS = 0.5, 6  # the gated bar is held at each plot's start until a test releases it
# the friction fit's 7 first-cycle runs of the 8-stem row (5-12 s of CPU measured): a bound for a hung run
FIT_RUNS_S = 600.0
RESOLUTION_MM = 0.254  # the SOCEM prints 0.01 in
TRACE_BUCKET_MM = 0.25  # the live trace's default travel bucket (web.trace_resolution_mm)
SETTINGS = "[plots]\nidle_end_s = 0\n"


class Session:
    def __init__(self, tmp: Path) -> None:
        from stemflex.drivers.emulators.socem import SocemEmulator

        trace = Trace.from_csv(REFERENCE_TRACE)
        self.trace = trace
        runs = [PlotRun(trace, pause_before_s=PAUSE_S) for _ in range(PLOTS)]
        player = PlayerConfig(rate_hz=RATE_HZ, speed_mm_s=SPEED_MM_S, noise_n=0.02, gated=True)
        self.emulator = SocemEmulator(runs, player)
        port = self.emulator.start()
        (tmp / "stemflex.toml").write_text(SETTINGS)
        (tmp / "plan.csv").write_text("plot_id,rep\nW1,1\nW2,1\nW3,2\n")
        args = ["--config", str(tmp / "stemflex.toml"), "--profile", "socem", "--port", port]
        args += ["--plan", str(tmp / "plan.csv"), "--web", "127.0.0.1:0", "--foxglove", "127.0.0.1:0"]
        self.daemon = Daemon(tmp, args, env={"STEMFLEX_CONTROL__TOKEN": TOKEN})
        self.daemon.start()
        status = json.loads(self.daemon.cli("status", "--json").stdout)
        screens = {s["kind"]: s for s in status["screens"]}
        self.url = screens["web"]["url"]
        self.foxglove_port = screens["foxglove"]["port"]
        self.csv = self.daemon.data_dir / "plots.csv"

    def held(self) -> int:
        """The plot at whose start the bar stands now (held), once the daemon has seen it there."""
        k = self.emulator.player.wait_held(HUNG_S)
        assert k < PLOTS, "the emulator has played all its plots"
        wait_held(self.daemon.socket, self.emulator, k, RESOLUTION_MM)
        return k

    def close(self) -> None:
        stop_both(self.daemon, self.emulator, check_exit=True)


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Session]:
    s = Session(tmp_path_factory.mktemp("web"))
    try:
        yield s
    finally:
        s.close()


def _sse(url: str, events: list[tuple[float, str, dict]], stop: threading.Event) -> None:
    with httpx.stream("GET", url, timeout=HUNG_S) as resp:
        name = ""
        for line in resp.iter_lines():
            if stop.is_set():
                return
            if line.startswith("event: "):
                name = line[7:]
            elif line.startswith("data: "):
                events.append((time.monotonic(), name, json.loads(line[6:])))


_HTTP = httpx.Client(timeout=HUNG_S)  # a bound for a hung daemon, not a measured quantity


def _covered(events: list[tuple[float, str, dict]], plot_id: str) -> float:
    """How far along the travel (mm) the live trace of ``plot_id`` has reached the screens."""
    traces = [d for _, n, d in list(events) if n == "trace" and d["plot_id"] == plot_id]
    return max((x for d in traces for x in d["x"] + d["tail_x"]), default=0.0)


def test_api_status_controls_token_and_plots(session: Session) -> None:
    url, daemon = session.url, session.daemon
    # read-only: the token in a header or in the URL; nothing without it
    assert _HTTP.get(url + "api/status").status_code == 401
    assert _HTTP.get(url + "api/plots").status_code == 401
    assert _HTTP.get(url + "api/status", headers={"Authorization": "Bearer wrong"}).status_code == 401
    status = _HTTP.get(url + f"api/status?token={TOKEN}").json()
    assert {"sources", "recording", "open_plot", "plan"} <= set(status)
    (src,) = status["sources"]
    assert src["name"] == "socem" and src["connected"] is True

    def rate_hz() -> float:  # the rate's window fills as the device's lines come in (0 at first)
        return float(_HTTP.get(url + f"api/status?token={TOKEN}").json()["sources"][0]["rate_hz"])

    # how close to the device's rate: host-time figures, bench_web's matter
    wait_for(lambda: rate_hz() > 0, "device rate on the status")
    assert status["recording"]["file"].endswith(".mcap") and status["recording"]["size_bytes"] > 0
    assert status["plan"] == {"index": 0, "total": 3, "next": "W1", "current": None}
    assert status["open_plot"] is None
    start = {"plot_id": "W1", **GEOMETRY}
    events: list[tuple[float, str, dict]] = []
    stop = threading.Event()
    reader = threading.Thread(target=_sse, args=(url + f"api/live?token={TOKEN}", events, stop), daemon=True)
    reader.start()
    k = session.held()
    # the bar stands still: zero the load cell (the daemon may have come up while the bar moved)
    tared = _HTTP.post(url + "api/tare", json={}, headers=AUTH)
    assert tared.json() == {"ok": True, "result": {"tared": True}}
    reply = _HTTP.post(url + "api/plot/start", json=start, headers=AUTH)
    assert reply.status_code == 200, reply.text
    assert reply.json()["result"]["started"] == "W1"
    assert reply.json()["result"]["plan"] == {"index": 1, "total": 3, "next": "W2"}
    during = _HTTP.get(url + "api/status", headers=AUTH).json()
    assert during["open_plot"]["plot_id"] == "W1" and during["plan"]["current"] == "W1"
    travel(daemon.socket, session.emulator, k, RESOLUTION_MM)
    travel_mm = session.trace.length_mm
    # the whole travel reached the screens while the plot was open, and the live peaks after it
    end_mm = travel_mm - 2 * TRACE_BUCKET_MM
    wait_for(lambda: _covered(events, "W1") >= end_mm, "the trace's end on the stream")
    covered_at = len(events)
    wait_for(lambda: any(n == "peaks" for _, n, _ in events[covered_at:]), "live peaks after the travel")
    reply = _HTTP.post(url + "api/plot/end", json={}, headers=AUTH)
    assert reply.json() == {"ok": True, "result": {"ended": "W1"}}
    deadline = time.monotonic() + HUNG_S
    while not any(n == "result" for _, n, _ in events) and time.monotonic() < deadline:
        time.sleep(0.05)
    stop.set()

    # controls: POST only, JSON only, bearer token only (the URL's token does not drive the cart)
    assert _HTTP.post(url + "api/plot/start", json=start).status_code == 401
    assert _HTTP.post(url + f"api/plot/start?token={TOKEN}", json=start).status_code == 401
    assert _HTTP.get(url + "api/plot/start", headers=AUTH).status_code == 405
    text = {**AUTH, "Content-Type": "text/plain"}
    plain = _HTTP.post(url + "api/plot/start", content=json.dumps(start), headers=text)
    assert plain.status_code == 415
    foreign = _HTTP.post(url + "api/plot/start", json=start, headers={**AUTH, "Origin": "http://evil.example"})
    assert foreign.status_code == 403
    assert _HTTP.get(url + "api/status", headers=AUTH).json()["open_plot"] is None  # none started one
    # the socket's validation, word for word
    bad = {"plot_id": "W1", "overrides": {"length_mm": 180.0, "lenght_mm": 1.0}}
    reply = _HTTP.post(url + "api/plot/start", json=bad, headers=AUTH)
    with pytest.raises(ControlError) as socket_error:
        request(daemon.socket, "plot_start", **bad)
    assert reply.status_code == 400 and reply.json()["error"] == str(socket_error.value)
    refused = _HTTP.post(url + "api/plot/end", json={}, headers=AUTH)
    assert refused.status_code == 400 and refused.json() == {"ok": False, "error": "no plot is open"}


    # the row the API gives is the row in plots.csv
    (row,) = [r for r in read_rows(session.csv) if r["plot_id"] == "W1"]
    rows = _HTTP.get(url + "api/plots", headers=AUTH).json()
    assert [r for r in rows if r["plot_id"] == "W1"] == [row]
    assert list(rows[0]) == list(read_rows(session.csv)[0])  # same columns, same order
    assert row["beams"] == "8" and row["length_mm"] == "180.00" and row["rep"] == "1"  # plan column kept
    assert row["ei_n_mm2"] and float(row["ei_n_mm2"]) > 0
    assert all(float(v) > 0.5 for v in row["fx_peaks_n"].split(";"))  # tared while the bar stood still
    day = row["start_time"][:10]
    assert _HTTP.get(url + f"api/plots?day={day}", headers=AUTH).json() == rows
    assert _HTTP.get(url + "api/plots?day=1999-01-01", headers=AUTH).json() == []
    assert _HTTP.get(url + "api/plots.csv", headers=AUTH).content == session.csv.read_bytes()

    # the live stream: the trace while the plot was open (waited for above; how many updates a
    # second and how soon after the samples is bench_web's), then the result card
    trace = [(t, d) for t, n, d in events if n == "trace" and d["plot_id"] == "W1"]
    points = sum(len(d["x"]) for _, d in trace)
    assert 0 < points <= 2 * travel_mm / TRACE_BUCKET_MM + 50  # decimated: <= 2 points per bucket
    (card,) = [d for _, n, d in events if n == "result"]
    assert card["result"]["plot_id"] == "W1"
    assert f"{card['result']['ei_n_mm2']:.1f}" == row["ei_n_mm2"]
    assert card["verdict"] == ("good" if not row["flags"] else "doubtful")
    assert len(card["peaks"]["x"]) == len(row["fx_peaks_n"].split(";"))
    assert card["model_curve"]["x"] and len(card["model_curve"]["peak_x"]) == 8
    live_peaks = [d for _, n, d in events if n == "peaks" and d["plot_id"] == "W1"]
    assert live_peaks and len(live_peaks[-1]["x"]) >= len(card["peaks"]["x"]) - 1  # found as it went

    # a history row opens its trace and peaks (what `stemflex figure` draws)
    got = _HTTP.get(url + "api/plot/trace", params={"plot_id": "W1", "token": TOKEN}).json()
    assert got["samples"] >= RATE_HZ * travel_mm / SPEED_MM_S - 1  # the travel's samples, held ones besides
    assert [f"{v:.4f}" for v in got["peaks"]["f"]] == row["fx_peaks_n"].split(";")
    assert got["model_curve"] is not None


def _local_hms(iso_utc: str) -> str:
    """The CSV's UTC start time in the browser's zone, as the page should print it (hh:mm:ss ZONE)."""
    from datetime import datetime
    from zoneinfo import ZoneInfo

    t = datetime.fromisoformat(iso_utc.replace("Z", "+00:00")).astimezone(ZoneInfo(BROWSER_ZONE))
    return t.strftime("%H:%M:%S ") + {"+0100": "CET", "+0200": "CEST"}[t.strftime("%z")]


def test_browser_live_trace_controls_result_and_history(session: Session, tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    folder = screens_folder(tmp_path)
    driver = open_page(session.url, TOKEN)
    try:
        wait = WebDriverWait(driver, HUNG_S, poll_frequency=0.05)
        wait.until(lambda d: d.find_element(By.ID, "conn").text == "live")
        wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, '#history tbody tr[data-plot-id="W1"]'))
        (w1,) = [r for r in read_rows(session.csv) if r["plot_id"] == "W1"]
        start_cell = driver.find_element(By.CSS_SELECTOR, '#history tbody tr[data-plot-id="W1"] td.c-start')
        assert start_cell.text == _local_hms(w1["start_time"])  # local time, with its zone
        assert driver.find_element(By.ID, "clock").text.endswith((" CET", " CEST"))
        status = _HTTP.get(session.url + "api/status", headers=AUTH).json()
        # a status field the daemon does not have is not shown (the page works with and without it)
        live_force = driver.find_element(By.ID, "live-force-box")
        assert live_force.is_displayed() == ("live_force_n" in status or "live_force_n" in status["daemon"])
        canvas = driver.find_element(By.ID, "trace")
        k = session.held()
        wait.until(lambda d: "Next: W2" in d.find_element(By.ID, "next-step").text)
        for name in VIEWS:
            shot(driver, folder, name, "idle")
        view(driver, "desktop")
        driver.find_element(By.ID, "in-plot-id").send_keys("W2")
        for key, el in (("length_mm", "in-length"), ("height_mm", "in-height"), ("spacing_mm", "in-spacing")):
            driver.find_element(By.ID, el).send_keys(str(GEOMETRY[key]))
        driver.find_element(By.ID, "in-beams").send_keys("8")
        driver.find_element(By.ID, "btn-start").click()
        wait.until(lambda d: d.find_element(By.ID, "plot-id").text == "W2")
        wait.until(lambda d: "started W2" in d.find_element(By.ID, "message").text)  # the answer
        assert driver.find_element(By.ID, "plot-state").text.startswith("open since ")
        driver.find_element(By.ID, "btn-tare").click()  # during a plot: the page asks first
        WebDriverWait(driver, HUNG_S).until(lambda d: d.switch_to.alert).dismiss()
        assert "started W2" in driver.find_element(By.ID, "message").text  # dismissed: nothing sent
        assert "W2 is open" in driver.find_element(By.ID, "next-step").text
        held = int(canvas.get_attribute("data-points") or 0)  # the bar stands at the start
        # open, the bar at the row's start (quick: the layout is checked idle and after the plot;
        # a plot held open here for tens of seconds stalls the daemon's command handling)
        for name in VIEWS:
            view(driver, name)
            driver.save_screenshot(str(folder / f"web-{name}-running.png"))
        view(driver, "desktop")
        # the bar is let go; half way along the row the trace as it grows
        player = session.emulator.player
        player.release()
        player.wait_travelled(k, HUNG_S, fraction=0.5)
        driver.save_screenshot(str(folder / "web-desktop-running-trace.png"))
        player.wait_travelled(k, HUNG_S)
        end = device_position_mm(session.emulator, plot_end_mm(session.emulator, k))
        wait_daemon_sees(session.daemon.socket, end, RESOLUTION_MM + 1e-6)
        # the page draws the trace while the plot is open: the travel's points before the end
        # (a point or two per travel bucket); how smoothly it grows is bench_web's matter
        full = 0.9 * session.trace.length_mm / TRACE_BUCKET_MM
        WebDriverWait(driver, HUNG_S, poll_frequency=0.05).until(
            lambda d: int(canvas.get_attribute("data-points") or 0) >= full
        )
        assert held < full
        driver.find_element(By.ID, "btn-end").click()
        wait.until(lambda d: d.find_element(By.ID, "result-plot").text == "W2")
        (row,) = [r for r in read_rows(session.csv) if r["plot_id"] == "W2"]
        card = driver.find_element(By.ID, "result-card")
        assert card.get_attribute("data-verdict") == ("good" if not row["flags"] else "doubtful")
        # the card rounds /result's EI to whole N*mm^2, the CSV keeps one decimal of it: within 0.55
        shown = float(driver.find_element(By.ID, "ei").text.replace(",", ""))
        assert abs(shown - float(row["ei_n_mm2"])) <= 0.55, (shown, row["ei_n_mm2"])
        assert driver.find_element(By.ID, "r-model").get_attribute("data-model") == row["model"]
        assert driver.find_element(By.ID, "r-estimator").get_attribute("data-estimator") == row["estimator"]
        wait.until(lambda d: d.find_element(By.ID, "trace").get_attribute("data-model") == "1")
        # the curve drawn is the curve of the model that solved the plot
        assert canvas.get_attribute("data-curve-model") == row["model"]
        assert int(canvas.get_attribute("data-peaks")) == len(row["fx_peaks_n"].split(";"))
        # the filled peaks are the m the card names, and the card's measured Fx is their mean
        m = int(row["m"])
        assert int(canvas.get_attribute("data-used")) == m
        assert driver.find_element(By.ID, "r-used").get_attribute("data-used") == str(m)
        assert driver.find_element(By.ID, "r-mu").text.startswith(f"m = {m} ")
        peaks = [float(v) for v in row["fx_peaks_n"].split(";")][:m]
        measured = float(driver.find_element(By.ID, "r-fx-measured").text.split(" N")[0])
        assert abs(measured - sum(peaks) / m) <= 0.0005 + 1e-4 * m  # 3 decimals shown, 4 in the CSV
        # the control's answer does not stay once the plot is over; the next step is named
        assert "started W2" not in driver.find_element(By.ID, "message").text
        assert "ended" in driver.find_element(By.ID, "message").text
        assert "Next: W3" in driver.find_element(By.ID, "next-step").text
        wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, '#history tbody tr[data-plot-id="W2"]'))
        assert driver.find_element(By.ID, "plan-next").text == "W3"
        for name in VIEWS:
            shot(driver, folder, name, "after")
        view(driver, "tablet-portrait")  # the history, further down on an upright tablet
        history_panel = driver.find_element(By.CSS_SELECTOR, "section.history")
        driver.execute_script("arguments[0].scrollIntoView({block: 'start'})", history_panel)
        driver.save_screenshot(str(folder / "web-tablet-portrait-after-history.png"))
        view(driver, "desktop")
        stats = driver.execute_script("return window.stemflexStats")
        assert stats["updates"] > 0 and stats["draws"] > 0
        # a history row opens its trace, with the solving model's curve
        w1_row = driver.find_element(By.CSS_SELECTOR, '#history tbody tr[data-plot-id="W1"]')
        driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", w1_row)  # not under the bar
        w1_row.click()
        history = driver.find_element(By.ID, "history-trace")
        wait.until(lambda d: int(history.get_attribute("data-points")) > 100)
        assert history.get_attribute("data-curve-model") == w1["model"]
        assert int(history.get_attribute("data-used")) == int(w1["m"])
    finally:
        close_page(driver)


def _measure(session: Session, start: dict) -> None:
    """One plot through the API: started at the row's start, the bar let go over the row, ended."""
    k = session.held()
    reply = _HTTP.post(session.url + "api/plot/start", json=start, headers=AUTH)
    assert reply.status_code == 200, reply.text
    travel(session.daemon.socket, session.emulator, k, RESOLUTION_MM)
    assert _HTTP.post(session.url + "api/plot/end", json={}, headers=AUTH).json()["ok"]


def _friction_shown(driver, row: dict[str, str], attempt: str) -> str:
    """The card's masses and bar friction for the plot of ``row``, once the page shows that result;
    checked against the row: the numbers as the CSV writes them, the fit's flag in words."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    WebDriverWait(driver, HUNG_S, poll_frequency=0.05).until(
        lambda d: d.find_element(By.ID, "result-plot").text == row["plot_id"]
        and d.find_element(By.ID, "result-card").get_attribute("data-attempt") == row["attempt"]
    )
    fitted = driver.find_element(By.ID, "r-friction").get_attribute("data-fitted")
    assert fitted == ("1" if row["bar_friction_fitted"] else ""), (attempt, fitted, row)
    masses = driver.find_element(By.ID, "r-masses").text
    assert row["head_mass_g"] == row["stem_mass_g"] == "0.000" and masses.startswith("none declared"), attempt
    text = driver.find_element(By.ID, "r-friction").text
    unresolved = "friction_unresolved" in row["flags"].split(";")
    # the friction EI was solved at first: the declared one, or (fitted, told apart) the fitted one
    solved_at_fit = bool(row["bar_friction_fitted"]) and not unresolved
    declared = f"declared {row['bar_friction']}" if solved_at_fit else f"{row['bar_friction']} declared"
    assert declared in text, (attempt, text, row["bar_friction"])
    if row["bar_friction_fitted"]:
        assert f"fitted {row['bar_friction_fitted']} ± {row['bar_friction_se']}" in text, (attempt, text)
    assert ("not told apart" in text) == unresolved, (attempt, text, row["flags"])
    flags = [li.get_attribute("title") for li in driver.find_elements(By.CSS_SELECTOR, "#r-flags li[title]")]
    assert flags == [f for f in row["flags"].split(";") if f], (attempt, flags, row["flags"])
    return text


def test_browser_shows_the_bar_friction_of_the_csv_row(session: Session, tmp_path: Path) -> None:
    """W3 with the bar's friction fitted to its trace (a plot start's bar_friction_fit=1): live, the
    fit's first-cycle runs of this 8-stem row outlast the plot end's 2 s bound, so the first W3 is
    pending and its runs go on in the background; measured again once they are done, W3 is fitted
    from the kept runs. Each time the card's masses and friction are the CSV row's."""
    from selenium.webdriver.common.by import By

    folder = screens_folder(tmp_path)
    start = {"plot_id": "W3", **GEOMETRY, "bar_friction_fit": 1}
    driver = open_page(session.url, TOKEN)
    try:
        wait_for(lambda: driver.find_element(By.ID, "conn").text == "live", "live page")
        _measure(session, start)
        wait_for(lambda: [r for r in read_rows(session.csv) if r["plot_id"] == "W3"], "W3's row")
        (first,) = [r for r in read_rows(session.csv) if r["plot_id"] == "W3"]
        _friction_shown(driver, first, "first")
        if "loads_pending" in first["flags"].split(";"):
            deadline = time.monotonic() + FIT_RUNS_S
            done = "loads' correction of plot W3 computed"
            while done not in session.daemon.output():
                assert "correction of plot W3 failed" not in session.daemon.output()
                assert time.monotonic() < deadline, f"the fit's runs not done within {FIT_RUNS_S} s"
                time.sleep(0.5)
        _measure(session, {**start, "remeasure": True})
        wait_for(lambda: len([r for r in read_rows(session.csv) if r["plot_id"] == "W3"]) == 2, "W3 again")
        again = [r for r in read_rows(session.csv) if r["plot_id"] == "W3"][1]
        assert again["attempt"] == "2" and again["bar_friction_fitted"] and again["bar_friction_se"], again
        assert "loads_pending" not in again["flags"], again  # the runs were kept: fitted within the bound
        text = _friction_shown(driver, again, "again")
        shown = driver.find_element(By.ID, "ei").text.replace(",", "")
        assert abs(float(shown) - float(again["ei_n_mm2"])) <= 0.55, (shown, again["ei_n_mm2"])
        for name in VIEWS:
            shot(driver, folder, name, "friction")
            assert driver.find_element(By.ID, "r-friction").text == text  # the same at every width
    finally:
        close_page(driver)


# what the page's controls send, the daemon not asked: each POST's path and body kept, answered ok
RECORD_CONTROLS = """
window.sentControls = [];
window.daemonFetch = window.daemonFetch || window.fetch;
window.fetch = (url, opts) => {
  if (!opts || opts.method !== "POST") return window.daemonFetch(url, opts);
  window.sentControls.push([url, JSON.parse(opts.body)]);
  const json = {headers: {"Content-Type": "application/json"}};
  return Promise.resolve(new Response('{"ok": true, "result": {}}', json));
};
"""


def test_browser_asks_for_the_friction_fit_and_says_what_to_do_next(session: Session, tmp_path: Path) -> None:
    """The start form's friction fit box: untouched it sends nothing (the settings' plots.bar_friction_fit,
    shown beside it, applies); ticked, a plot's bar_friction_fit=1 and its row has the fit tried (W4).
    The what-next line asks to measure again only where a flag is one a new run can help with; a plot
    flagged friction_unresolved alone gets the declared friction and the calibration instead."""
    from selenium.webdriver.common.by import By

    folder = screens_folder(tmp_path)
    driver = open_page(session.url, TOKEN)
    try:
        wait_for(lambda: driver.find_element(By.ID, "conn").text == "live", "live page")
        assert _HTTP.get(session.url + "api/status", headers=AUTH).json()["bar_friction_fit_default"] is False
        box = driver.find_element(By.ID, "in-friction-fit")
        shown = driver.find_element(By.ID, "fit-default")
        wait_for(lambda: shown.text == "settings: off", "the settings' default beside the box")
        assert not box.is_selected()
        driver.find_element(By.ID, "in-plot-id").send_keys("W4")
        for key, el in (("length_mm", "in-length"), ("height_mm", "in-height"), ("spacing_mm", "in-spacing")):
            driver.find_element(By.ID, el).send_keys(str(GEOMETRY[key]))
        driver.find_element(By.ID, "in-beams").send_keys("8")
        start = {"plot_id": "W4", **GEOMETRY}

        def sent(script: str) -> list:
            return driver.execute_script(RECORD_CONTROLS + script + "; return window.sentControls")

        assert sent('$("btn-start").click()') == [["/api/plot/start", start]]  # untouched: not sent
        box.click()
        assert sent('$("btn-start").click()') == [["/api/plot/start", {**start, "bar_friction_fit": 1}]]
        assert sent('$("btn-start-next").onclick()') == [["/api/plot/next", {}]]  # the plan's path as it was
        # settings with the fit on: the ticked box asks for nothing, unticked it asks for no fit
        on = 'showFitDefault({bar_friction_fit_default: true}); $("btn-start").click(); '
        on += '$("in-friction-fit").checked = false; $("btn-start").click(); '
        on += '$("in-friction-fit").checked = true; showFitDefault(lastStatus)'
        assert sent(on) == [["/api/plot/start", start], ["/api/plot/start", {**start, "bar_friction_fit": 0}]]
        driver.execute_script("window.fetch = window.daemonFetch")
        assert box.is_selected()

        k = session.held()
        driver.find_element(By.ID, "btn-start").click()
        wait_for(lambda: "started W4" in driver.find_element(By.ID, "message").text, "W4 started")
        travel(session.daemon.socket, session.emulator, k, RESOLUTION_MM)
        driver.find_element(By.ID, "btn-end").click()
        wait_for(lambda: [r for r in read_rows(session.csv) if r["plot_id"] == "W4"], "W4's row")
        (row,) = [r for r in read_rows(session.csv) if r["plot_id"] == "W4"]
        flags = [f for f in row["flags"].split(";") if f]
        # no masses, no friction declared: a correction pending is the fit's (docs/hifi.md)
        assert row["bar_friction_fitted"] or {"friction_unresolved", "loads_pending"} & set(flags), row
        wait_for(lambda: driver.find_element(By.ID, "result-plot").text == "W4", "W4's card")
        line = driver.find_element(By.ID, "next-step")
        wait_for(lambda: line.get_attribute("data-kind") in ("ok", "warn", "bad"), "W4's next step")
        assert line.text.startswith("W4 "), line.text
        table = driver.execute_script("return FLAGS")
        again = any(table[f].get("again") for f in flags) or (not flags and not row["ei_n_mm2"])
        rerun = ("measure it again if the row was disturbed",
                 "measure it again (type W4, tick measure again, Start)")  # fmt: skip
        assert any(r in line.text for r in rerun) == again, (line.text, flags)
        assert line.get_attribute("data-again") == ("1" if again else "")
        if "friction_unresolved" in flags:
            assert f"declared bar friction {row['bar_friction']}" in line.text, line.text
        view(driver, "desktop")  # the layout is _shot's elsewhere (W4 may have no EI: pending)
        driver.execute_script("window.scrollTo(0, 0)")
        driver.save_screenshot(str(folder / "web-desktop-fit-next.png"))  # the line and the card
        driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", box)
        driver.save_screenshot(str(folder / "web-desktop-fit.png"))  # the box, ticked, under the card

        def step(verdict: str, flags: list[str], **values: object) -> list:
            card = {"verdict": verdict, "result": {"plot_id": "X1", "flags": flags, **values}}
            return driver.execute_script("return resultStep(arguments[0], 'Next: X2.')", card)

        kind, text, again = step("doubtful", ["friction_unresolved"], bar_friction=0.15)
        assert (kind, again) == ("warn", False) and "measure it again" not in text, text
        assert "declared bar friction 0.150" in text and "stemflex calibrate-friction" in text, text
        assert text.endswith(" Next: X2."), text
        kind, text, again = step("doubtful", ["friction_unresolved", "noise_high"], bar_friction=0.15)
        assert again and "measure it again if the row was disturbed" in text and "0.150" in text, text
        assert step("doubtful", ["encoder_backwards"])[2] is True
        kind, text, again = step("doubtful", ["near_buckling"], head_mass_g=2.5, stem_mass_g=0.75)
        assert not again and "weigh the heads" in text and "head 2.500 g, stem 0.750 g" in text, text
        kind, text, again = step("failed", ["geometry_invalid"])
        assert (kind, again) == ("bad", False) and "measure it again" not in text, text
        kind, text, again = step("failed", [], error="no stem slip found")
        assert again and "measure it again (type X1, tick measure again, Start)" in text, text
        assert step("good", [])[:2] == ["ok", "X1 is good. Next: X2."]
    finally:
        close_page(driver)


def test_foxglove_live_server_speaks_its_protocol(session: Session) -> None:
    import asyncio

    import websockets

    async def talk() -> tuple[dict, dict, list[dict]]:
        uri = f"ws://127.0.0.1:{session.foxglove_port}"
        # foxglove-sdk 0.30 speaks the protocol as `foxglove.sdk.v1` (and refuses the old name alone)
        protocols = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
        # close_timeout: the SDK's server does not answer a client's close frame; no need to wait 10 s
        async with websockets.connect(uri, subprotocols=protocols, max_size=None, close_timeout=0.5) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            info, channels = None, {}
            while info is None or "/samples/force" not in channels:
                msg = json.loads(await asyncio.wait_for(ws.recv(), HUNG_S))
                if msg["op"] == "serverInfo":
                    info = msg
                elif msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            force = channels["/samples/force"]
            subscribe = {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": force["id"]}]}
            await ws.send(json.dumps(subscribe))
            bodies = []
            while len(bodies) < 20:
                data = await asyncio.wait_for(ws.recv(), HUNG_S)
                if isinstance(data, bytes) and data[0] == 0x01:  # message data
                    sub_id, log_time_ns = struct.unpack_from("<IQ", data, 1)
                    assert sub_id == 7 and log_time_ns > 0
                    bodies.append(json.loads(data[13:]))
            return info, channels, bodies

    info, channels, bodies = asyncio.run(talk())
    assert info["name"] == "stemflex"
    expected = {"/samples/force", "/samples/position", "/plot", "/peaks", "/result", "/control", "/gap"}
    assert expected <= set(channels)
    assert channels["/result"]["encoding"] == "json"
    assert channels["/result"]["schemaName"] == "stemflex.PlotResult"
    assert all(b["source"] == "socem" and isinstance(b["force_n"], float) for b in bodies)
    times = [b["t_s"] for b in bodies]
    assert times == sorted(times)


def test_foxglove_layout_names_topics_the_bundled_sessions_hold() -> None:
    import re

    from mcap.reader import make_reader

    root = Path(__file__).resolve().parent.parent
    layout = (root / "config" / "foxglove_layout.json").read_text()
    json.loads(layout)
    named = set(re.findall(r'"(/[a-z_/]+)(?:[.\[]|")', layout))
    assert {"/samples/force", "/samples/position", "/result", "/peaks"} <= named
    sessions = sorted((root / "replay_data").glob("*.mcap"))
    assert sessions
    for path in sessions:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        topics = {ch.topic for ch in summary.channels.values()}
        assert named <= topics, (path.name, named - topics)
