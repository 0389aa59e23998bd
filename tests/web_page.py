"""The operator's page in headless Chromium, for the browser tests: opened on a live daemon with its
token, in a zone not the host's; the screens it is made for, their layout check and screenshots.

Timeouts are bounds for a hung run (``HUNG_S``), never a measured quantity.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from browser import chromium
from gated_drive import HUNG_S

# the screens the page is made for: (width, height) in CSS px, touch; a tablet is 800 x 1280 upright
VIEWS = {
    "desktop": (1440, 900, False),
    "tablet-portrait": (800, 1280, True),
    "tablet-landscape": (1280, 800, True),
}
BROWSER_ZONE = "Europe/Zurich"  # not the host's UTC: the page must say which time it shows
MIN_TOUCH_PX = 44  # the smallest touch target (Apple HIG, WCAG 2.5.5)


def wait_for(condition: Callable[[], object], what: str) -> None:
    """Until ``condition()`` holds; fails naming ``what`` after ``HUNG_S``."""
    deadline = time.monotonic() + HUNG_S
    while not condition():
        assert time.monotonic() < deadline, f"no {what} within {HUNG_S} s"
        time.sleep(0.02)


def screens_folder(tmp_path: Path) -> Path:
    """Where a test's pictures go: SCREENSHOTS_DIR=docs/screens takes the ones docs/web.md shows."""
    folder = Path(os.environ.get("SCREENSHOTS_DIR") or tmp_path)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def open_page(url: str, token: str) -> Any:
    """Chromium on the live page at ``url`` with ``token`` in its URL, in the browser's zone (not the
    host's UTC)."""
    driver: Any = chromium(1600, 1400)
    try:
        driver.execute_cdp_cmd("Emulation.setTimezoneOverride", {"timezoneId": BROWSER_ZONE})
        driver.get(url + f"?token={token}")
    except BaseException:
        driver.quit()
        raise
    return driver


def close_page(driver: Any) -> None:
    """The browser's console printed (pytest shows it where the test failed), then the browser quit."""
    try:
        for entry in driver.get_log("browser"):
            print("BROWSER", entry)
    finally:
        driver.quit()


def view(driver: Any, name: str) -> None:
    """The page at one of ``VIEWS``' sizes, touch as that screen has it, redrawn for it."""
    width, height, touch = VIEWS[name]
    driver.execute_cdp_cmd(
        "Emulation.setDeviceMetricsOverride",
        {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
    )
    driver.execute_cdp_cmd("Emulation.setTouchEmulationEnabled", {"enabled": touch, "maxTouchPoints": 5})
    # the charts redraw for the new size on the next animation frame
    driver.execute_script("window.dispatchEvent(new Event('resize'))")
    driver.execute_async_script("requestAnimationFrame(() => requestAnimationFrame(arguments[0]))")


def check_layout(driver: Any, name: str) -> None:
    """What a tablet in either orientation needs: buttons a finger hits, a history table whose id and
    EI are in view without scrolling sideways, local times with their zone."""
    from selenium.webdriver.common.by import By

    width = VIEWS[name][0]
    assert driver.execute_script("return window.innerWidth") == width
    view_h = driver.execute_script("return window.innerHeight")
    buttons = driver.find_elements(By.CSS_SELECTOR, ".actions .buttons button")
    assert [b.text for b in buttons] == ["Start", "Start next", "End", "End + next", "Tare"]
    for button in buttons:
        r = button.rect
        assert r["height"] >= MIN_TOUCH_PX, (name, button.text, r)
        # in view without scrolling (the page is at its top)
        assert r["y"] >= 0 and r["y"] + r["height"] <= view_h, (name, button.text, r, view_h)
    wrap = driver.find_element(By.CSS_SELECTOR, ".table-wrap")
    widths = "return [arguments[0].scrollWidth, arguments[0].clientWidth]"
    scroll_w, client_w = driver.execute_script(widths, wrap)
    assert scroll_w <= client_w, (name, scroll_w, client_w)  # nothing scrolls away sideways
    box = wrap.rect
    row = driver.find_element(By.CSS_SELECTOR, "#history tbody tr")
    for cls in ("c-id", "c-ei"):
        cell = row.find_element(By.CSS_SELECTOR, "td." + cls)
        r = cell.rect
        inside = box["x"] <= r["x"] and r["x"] + r["width"] <= box["x"] + box["width"] + 0.5
        assert inside, (name, cls, r, box)
        assert cell.text and cell.text != "–"
    for cell in row.find_elements(By.CSS_SELECTOR, "td:not(.c-flags)"):  # no number cut short
        inner = driver.execute_script("return [arguments[0].scrollWidth, arguments[0].clientWidth]", cell)
        assert inner[0] <= inner[1], (name, cell.text, inner)
    assert driver.execute_script("return document.documentElement.scrollWidth") <= width  # the page itself


def shot(driver: Any, folder: Path, name: str, state: str) -> None:
    """``web-<view>-<state>.png`` of the page's top at view ``name``, its layout checked first."""
    view(driver, name)
    driver.execute_script("window.scrollTo(0, 0)")
    check_layout(driver, name)
    driver.save_screenshot(str(folder / f"web-{name}-{state}.png"))
