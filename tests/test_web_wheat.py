"""The operator's page on wheat-like rows: the card's masses, friction and EI, and the near-buckling
advice, typed into the start form in headless Chromium and checked against plots.csv.

The reference (`stemflex simulate`: 4 stems, l 800 mm, h 600 mm (0.75 l), s 20 mm, EI 35,000 N*mm^2,
bar friction 0.15, 12 segments, bar steps of 8 mm) draws two rows: wheat (head 2.5 g, stem 1 g: the
heads at 0.21 of the stems' buckling load) and heavy-headed (head 6.55 g, stem 1.5 g: 0.51 of it).
The SOCEM emulator plays them on a pty (gated, noise 0.5 mN) into `stemflex run --web 127.0.0.1:0`
with a bearer token; each plot is started from the page's form (id, l, h, s, stems, head mass, stem
mass, bar friction typed in), the bar driven through the row, the plot ended with End. The daemon's
settings are its defaults (`solver.model = auto`, `solver.estimator = auto`: exact mode and the
first m peaks where loads are declared, docs/processing.md) but for `plots.idle_end_s = 0`. (The
first stem's maximum stands 150 mm before its slip here: the spacing is read between the slips, not
the maxima, which read 83 mm for 20 on three stems and flagged every plot spacing_mismatch.)

Exact mode with loads needs reference runs the first time it meets a geometry and its loads; the
live daemon bounds a plot end at 2 s (`loads_bound`), so a first plot may be pending (no EI,
`solver_error` and `loads_pending`; its card says so and its what-next line names the re-measure).
Each row is measured twice: once cold, once after the daemon's log says its correction was computed
(the second attempt started from the page with its "measure again" box ticked: the daemon refuses an
id already in plots.csv otherwise).

Shown, for every attempt: the card's EI is the row's to the card's rounding (whole N*mm^2; the CSV
keeps one decimal: within 0.55), its masses and friction are the row's and the typed ones (2.5 g, 1 g,
0.15, as the CSV writes them: 3 decimals), its flag list is the row's. For the second attempts: the
row's EI within 2 % of the simulated EI; the card's `Fx model` (the drawn curve's first peak) is the
row's Fx and within 2 % of the reference's first peak (drawn weightless it stood 12 % over the wheat
row's); the heavy row is `near_buckling` exactly where the declared head and stem weight are over
half of pi^2 EI / (4 l^2) at its EI (computed here, not read from the solver), and the what-next line
gives that flag's advice, weigh the heads, with the declared masses. No other flag, and no line
asks for a new run: the wheat row is good.

Tolerances: 2 % is the issue's target for declared masses and friction. The trace's mesh moves the
first stem's peak by 0.16 % (wheat) and 0.31 % (heavy) from 12 to 24 segments (measured once), the
loads' correction is within 0.13 % of direct 48-segment runs (docs/hifi.md), and the SOCEM's 0.001 N
print is 0.35 % and 0.54 % of the two rows' first peaks (0.287 and 0.186 N). The heavy head is chosen
inside the range exact mode's correction was checked on (W l^2/EI <= 1.2, q l^3/EI <= 0.4 at the
row's EI: between 34,300 and 35,700 N*mm^2 the row is near buckling and inside it), else the row
would be flagged `loads_outside_checked` too, whose advice covers this one.
"""

from __future__ import annotations

import json
import math
import subprocess
import time
from pathlib import Path
from typing import Any

from daemon_harness import CLI, Daemon, stop_both
from gated_drive import HUNG_S, travel, wait_held
from stemflex.daemon.results.plots_csv import read_rows
from stemflex.drivers.emulators.player import PlayerConfig
from stemflex.drivers.emulators.socem import SocemEmulator
from stemflex.drivers.emulators.trace import PlotRun, Trace
from web_page import VIEWS, close_page, open_page, screens_folder, shot, view, wait_for

EI = 35_000.0  # N*mm^2, the simulated stems'
ROW = {"length_mm": 800.0, "height_mm": 600.0, "spacing_mm": 20.0, "beams": 4}
WHEAT = {"head_mass_g": 2.5, "stem_mass_g": 1.0, "bar_friction": 0.15}
HEAVY = {"head_mass_g": 6.55, "stem_mass_g": 1.5, "bar_friction": 0.15}
PLOTS = (("W-1", WHEAT), ("W-2", HEAVY))  # each measured twice, in this order: W-1, W-2, W-1, W-2
TOKEN = "wheat-cart-91c2-token"
RESOLUTION_MM = 0.254  # the SOCEM prints 0.01 in
TOLERANCE = 0.02
GRAVITY_N_PER_G = 9.81e-3
STEM_AT_TIP = (math.pi**2 / 4) / 7.837  # a stem's own weight counts this much at its tip (Dunkerley)
# the correction's cold runs of one row and its loads (measured 25-100 s here, the worker at nice +5
# on this loaded 2-core machine): a bound for hung runs, not a measured quantity
RUNS_S = 600.0
FORM = {"plot_id": "in-plot-id", "length_mm": "in-length", "height_mm": "in-height",
        "spacing_mm": "in-spacing", "beams": "in-beams", "head_mass_g": "in-head-mass",
        "stem_mass_g": "in-stem-mass", "bar_friction": "in-bar-friction"}  # fmt: skip


def _simulate(loads: dict[str, float], out: Path) -> subprocess.Popen[str]:
    """`stemflex simulate` of the row with ``loads`` started: its trace to ``out``, its peaks (JSON)
    on its stdout."""
    args = ["simulate", "--ei", str(EI), "--segments", "12", "--step", "8", "--json", "-o", str(out)]
    for key, value in {**ROW, **loads}.items():  # length_mm -> --length, head_mass_g -> --head-mass-g
        args += ["--" + key.removesuffix("_mm").replace("_", "-"), f"{value:g}"]
    return subprocess.Popen([*CLI, *args], stdout=subprocess.PIPE, text=True)


def _buckling_fraction(loads: dict[str, float], ei_n_mm2: float) -> float:
    """(head + 0.315 x stem weight) / pi^2 EI / (4 l^2): 1 buckles the clamped stem."""
    weight_n = (loads["head_mass_g"] + STEM_AT_TIP * loads["stem_mass_g"]) * GRAVITY_N_PER_G
    return weight_n / (math.pi**2 * ei_n_mm2 / (4 * ROW["length_mm"] ** 2))


class Session:
    """The two rows drawn, the emulator playing each twice (W-1, W-2, W-1, W-2), the daemon serving
    the page; stopped on leaving (the daemon must exit cleanly where the test passed)."""

    def __init__(self, tmp: Path) -> None:
        tmp.mkdir(parents=True, exist_ok=True)
        sims = {pid: _simulate(loads, tmp / f"{pid}.csv") for pid, loads in PLOTS}  # the two at once
        self.first_peak_n: dict[str, float] = {}  # the reference's first Fx peak of each row
        for pid, proc in sims.items():
            out, _ = proc.communicate(timeout=10 * HUNG_S)
            assert proc.returncode == 0, pid
            self.first_peak_n[pid] = float(json.loads(out)["fx_peaks"][0])
        traces = {pid: Trace.from_csv(tmp / f"{pid}.csv") for pid, _ in PLOTS}
        runs = [PlotRun(traces[pid], 0.5) for _ in range(2) for pid, _ in PLOTS]
        config = PlayerConfig(rate_hz=1000.0, speed_mm_s=200.0, noise_n=0.0005, seed=3, gated=True)
        self.emulator = SocemEmulator(runs, config)
        self.plots = len(runs)
        port = self.emulator.start()
        (tmp / "stemflex.toml").write_text("[plots]\nidle_end_s = 0\n")
        args = ["--config", str(tmp / "stemflex.toml"), "--profile", "socem", "--port", port,
                "--web", "127.0.0.1:0"]  # fmt: skip
        # the unit's WatchdogSec: the plot end holds the loop up to its 2 s bound
        self.daemon = Daemon(tmp, args, watchdog_usec=10_000_000, env={"STEMFLEX_CONTROL__TOKEN": TOKEN})
        try:
            self.daemon.start()
            status = json.loads(self.daemon.cli("status", "--json").stdout)
        except BaseException:
            stop_both(self.daemon, self.emulator)
            raise
        (web,) = [s for s in status["screens"] if s["kind"] == "web"]
        self.url = web["url"]
        self.csv = self.daemon.data_dir / "plots.csv"

    def rows(self, plot_id: str) -> list[dict[str, str]]:
        return [r for r in read_rows(self.csv) if r["plot_id"] == plot_id] if self.csv.exists() else []

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        stop_both(self.daemon, self.emulator, check_exit=exc[0] is None)  # a failure stays the one shown


def _measure(driver: Any, session: Session, plot_id: str, loads: dict[str, float], again: bool) -> dict:
    """One plot from the page: its id, the row's geometry and ``loads`` typed into the start form
    (``again``: the "measure again" box ticked), Start, the bar through the row, End; its CSV row."""
    from selenium.webdriver.common.by import By

    k = session.emulator.player.wait_held(HUNG_S)
    assert k < session.plots, "the emulator has played all its plots"
    wait_held(session.daemon.socket, session.emulator, k, RESOLUTION_MM)
    for key, value in [("plot_id", plot_id), *ROW.items(), *loads.items()]:
        field = driver.find_element(By.ID, FORM[key])
        field.clear()
        field.send_keys(f"{value:g}" if key != "plot_id" else value)
    box = driver.find_element(By.ID, "in-remeasure")
    if box.is_selected() != again:
        box.click()
    before = len(session.rows(plot_id))
    driver.find_element(By.ID, "btn-start").click()
    message = driver.find_element(By.ID, "message")
    wait_for(lambda: f"started {plot_id}" in message.text or "refused" in message.text, f"{plot_id} started")
    assert f"started {plot_id}" in message.text, message.text
    assert not box.is_selected()  # the box asks for one re-measure only
    travel(session.daemon.socket, session.emulator, k, RESOLUTION_MM)
    driver.find_element(By.ID, "btn-end").click()
    wait_for(lambda: len(session.rows(plot_id)) == before + 1, f"{plot_id}'s row")
    row = session.rows(plot_id)[-1]
    assert row["attempt"] == str(before + 1), row
    card = driver.find_element(By.ID, "result-card")
    wait_for(lambda: driver.find_element(By.ID, "result-plot").text == plot_id
             and card.get_attribute("data-attempt") == row["attempt"], f"{plot_id}'s card")  # fmt: skip
    line = driver.find_element(By.ID, "next-step")
    wait_for(lambda: line.get_attribute("data-kind") in ("ok", "warn", "bad"), f"{plot_id}'s next step")
    # the history's newest row is this one (the layout check reads the table's first row; read in
    # one script: the table is drawn anew whenever the history comes in)
    newest = 'const tr = document.querySelector("#history tbody tr"); return tr && tr.dataset.startTime'
    wait_for(lambda: driver.execute_script(newest) == row["start_time"], f"{plot_id} in the history")
    return row


def _card_is_the_row(driver: Any, row: dict[str, str], loads: dict[str, float]) -> None:
    """The card's EI, masses, friction and flags are the CSV row's, and the masses and friction are
    the ones typed (as the CSV writes them: 3 decimals)."""
    from selenium.webdriver.common.by import By

    what = (row["plot_id"], row["attempt"])
    typed = {key: f"{value:.3f}" for key, value in loads.items()}
    assert {key: row[key] for key in typed} == typed, (what, row)
    masses = driver.find_element(By.ID, "r-masses").text
    assert masses == f"head {row['head_mass_g']} g, stem {row['stem_mass_g']} g", (what, masses)
    assert masses == f"head {loads['head_mass_g']:.3f} g, stem {loads['stem_mass_g']:.3f} g", what
    friction = driver.find_element(By.ID, "r-friction")
    assert not row["bar_friction_fitted"] and friction.get_attribute("data-fitted") == "", (what, row)
    assert friction.text == f"{row['bar_friction']} declared" == f"{loads['bar_friction']:.3f} declared"
    # the filled peaks and their mean, also where no EI came of them (pending): the row's m and Fx
    used = driver.find_element(By.ID, "r-used")
    filled = used.get_attribute("data-used")
    assert filled == row["m"] and used.text.startswith(row["m"] + ": "), (what, filled, used.text)
    measured = float(driver.find_element(By.ID, "r-fx-measured").text.split(" N")[0])
    assert abs(measured - float(row["fx_peak_n"])) <= 0.0005 + 1e-4, (what, measured, row)  # 3 decimals, 4
    shown = driver.find_element(By.ID, "ei").text
    if row["ei_n_mm2"]:
        # the card rounds /result's EI to whole N*mm^2, the CSV keeps one decimal of it: within 0.55
        assert abs(float(shown.replace(",", "")) - float(row["ei_n_mm2"])) <= 0.55, (what, shown, row)
    else:
        assert shown == "no EI", (what, shown)
    flags = [li.get_attribute("title") for li in driver.find_elements(By.CSS_SELECTOR, "#r-flags li[title]")]
    assert flags == [f for f in row["flags"].split(";") if f], (what, flags, row["flags"])


def _pending_or_loaded(driver: Any, row: dict[str, str]) -> bool:
    """A first attempt: pending (its card says no EI and its line names the re-measure), or, its runs
    done within the bound (a quiet machine) or stood in for (`loads_approximate`), its loaded EI
    within 2 %. True where its runs go on (pending or stood in for)."""
    from selenium.webdriver.common.by import By

    flags = set(row["flags"].split(";"))
    if row["ei_n_mm2"]:
        assert not {"solver_error", "loads_pending"} & flags, row
        assert abs(float(row["ei_n_mm2"]) / EI - 1.0) <= TOLERANCE, row
        return "loads_approximate" in flags
    assert {"solver_error", "loads_pending"} <= flags, row
    line = driver.find_element(By.ID, "next-step").text
    assert line.startswith(f"{row['plot_id']} failed (") and "tick measure again" in line, line
    return True


def _wait_runs(session: Session, plot_id: str) -> None:
    """Until the daemon's log says the correction of ``plot_id``'s first attempt was computed."""
    deadline = time.monotonic() + RUNS_S
    done = f"loads' correction of plot {plot_id} computed"
    while done not in session.daemon.output():
        assert f"correction of plot {plot_id} failed" not in session.daemon.output()
        assert time.monotonic() < deadline, f"the runs of {plot_id} not done within {RUNS_S} s"
        time.sleep(0.5)


def test_page_shows_the_wheat_row_and_the_near_buckling_advice(tmp_path: Path) -> None:
    t0 = time.monotonic()
    folder = screens_folder(tmp_path / "screens")
    with Session(tmp_path / "daemon") as session:
        _both_rows_twice(session, folder)
    print(f"{time.monotonic() - t0:.0f} s in all")


def _both_rows_twice(session: Session, folder: Path) -> None:
    """Each row typed, measured and checked on the page: cold first, then again once its runs are kept."""
    from selenium.webdriver.common.by import By

    driver = open_page(session.url, TOKEN)
    try:
        view(driver, "desktop")
        wait_for(lambda: driver.find_element(By.ID, "conn").text == "live", "live page")
        first: dict[str, bool] = {}
        for plot_id, loads in PLOTS:  # cold: pending where the runs outlast the plot end's bound
            row = _measure(driver, session, plot_id, loads, again=False)
            _card_is_the_row(driver, row, loads)
            first[plot_id] = _pending_or_loaded(driver, row)
            if "loads_pending" in row["flags"] and plot_id == "W-1":  # no EI: not the layout check's
                driver.execute_script("window.scrollTo(0, 0)")
                driver.save_screenshot(str(folder / "web-desktop-wheat-pending.png"))
        errors: dict[str, float] = {}
        for plot_id, loads in PLOTS:
            if first[plot_id]:
                _wait_runs(session, plot_id)
            row = _measure(driver, session, plot_id, loads, again=True)
            assert row["attempt"] == "2" and row["model"] == "hifi" and row["estimator"] == "peaks", row
            _card_is_the_row(driver, row, loads)
            flags = [f for f in row["flags"].split(";") if f]
            assert not {"solver_error", "loads_pending"} & set(flags), row  # the runs were kept
            errors[plot_id] = float(row["ei_n_mm2"]) / EI - 1.0
            assert abs(errors[plot_id]) <= TOLERANCE, row
            # the model drawn is the loaded one: its first peak at this EI is the Fx EI came from, the
            # reference's first peak (the weightless curve at this EI stood 12 % over the wheat row's)
            model_fx = float(driver.find_element(By.ID, "r-fx").text.split(" N")[0])
            assert abs(model_fx - float(row["fx_peak_n"])) <= 0.0005 + 1e-4, (model_fx, row)  # 3 decimals, 4
            reference = session.first_peak_n[plot_id]
            assert abs(model_fx / reference - 1.0) <= TOLERANCE, (model_fx, reference)
            # near buckling where the heads and the stems' weight pass half the buckling load at the
            # row's EI; the heavy heads do, below buckling, the wheat heads do not
            fraction = _buckling_fraction(loads, float(row["ei_n_mm2"]))
            assert ("near_buckling" in flags) == (fraction > 0.5), (fraction, row)
            line = driver.find_element(By.ID, "next-step").text
            weigh = f"weigh the heads and check the declared masses (head {row['head_mass_g']} g, "
            weigh += f"stem {row['stem_mass_g']} g)"
            expected = {"near_buckling"} if plot_id == "W-2" else set()
            assert set(flags) == expected, row
            assert abs(float(row["spacing_estimated_mm"]) / ROW["spacing_mm"] - 1.0) < 0.05, row  # the slips
            assert "measure it again" not in line, line  # a new run does not help with the heads' weight
            if plot_id == "W-1":
                assert fraction < 0.3 and line.startswith("W-1 is good."), (fraction, line)
                for name in VIEWS:
                    shot(driver, folder, name, "wheat")
            else:
                assert 0.5 < fraction < 1.0 and line.startswith("W-2 is doubtful (") and weigh in line, line
                assert driver.find_element(By.ID, "result-card").get_attribute("data-verdict") == "doubtful"
                for name in VIEWS:
                    shot(driver, folder, name, "near-buckling")
        print(f"EI error: wheat {errors['W-1']:+.2%}, heavy heads {errors['W-2']:+.2%}; first attempts "
              f"pending or stood in for: {first}")  # fmt: skip
    finally:
        close_page(driver)
