"""The battery report opened in headless Chromium: no console errors, no page errors, no
image that failed to load, nothing fetched from outside the page, and the replay works.

Needs the Debian ``chromium`` package (/usr/bin/chromium) and the ``playwright`` Python
package (the ``dev`` extra), which drives that browser (``playwright install`` is not
used: its downloads are not reachable here). CI installs both (``.ci/run``); without
them the test is skipped and says which is missing.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import pytest
from report_cases import EVIL, build

from testbed.reports.report import CHROMIUM_ARGS, chromium_path, screenshot, write_report

CHROMIUM = chromium_path() or "/usr/bin/chromium"
ARGS = list(CHROMIUM_ARGS)

_missing = [what for what, ok in (
    ("the chromium browser (apt-get install chromium)", Path(CHROMIUM).is_file()),
    ("the playwright package (pip install -e '.[dev]')",
     importlib.util.find_spec("playwright") is not None)) if not ok]
pytestmark = pytest.mark.skipif(bool(_missing), reason="needs " + " and ".join(_missing))

_BROKEN_IMAGES = """() => Array.from(document.images)
    .filter(i => !i.complete || i.naturalWidth === 0).map(i => i.alt)"""


@pytest.fixture(scope="module")
def report_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_report(build(tmp_path_factory.mktemp("report-browser")))


def test_report_in_chromium(report_path: Path, tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    problems: list[str] = []
    requests: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1300, "height": 900})

            def on_console(msg: Any) -> None:
                if msg.type in ("error", "warning"):
                    problems.append(f"console {msg.type}: {msg.text}")

            page.on("console", on_console)
            page.on("pageerror", lambda err: problems.append(f"page error: {err}"))
            page.on("dialog", lambda d: (problems.append(f"dialog: {d.message}"), d.dismiss()))
            page.on("request", lambda r: requests.append(r.url))
            page.on("requestfailed", lambda r: problems.append(f"request failed: {r.url}"))
            page.goto(report_path.as_uri(), wait_until="load")
            assert page.title() == f"Battery {EVIL}"  # shown as text, not run
            n_images = page.evaluate("() => document.images.length")
            assert n_images >= 16
            assert page.evaluate(_BROKEN_IMAGES) == []

            # the replay: the slider and the play button swap the frames in place
            replay = page.locator(".replay").first
            slider = replay.locator(".slider")
            top = replay.locator('img[data-view="top"]')
            label = replay.locator(".label")
            before_src, before_label = top.get_attribute("src"), label.text_content()
            slider.fill("0")  # sets the value and fires input
            assert top.get_attribute("src") != before_src
            assert label.text_content() != before_label
            assert label.text_content().startswith("t = ")
            replay.locator(".play").click()
            page.wait_for_function(
                "el => +el.value >= 2", arg=slider.element_handle(), timeout=10_000)
            replay.locator(".play").click()  # pause
            assert page.evaluate(_BROKEN_IMAGES) == []
            page.screenshot(path=str(tmp_path / "report.png"), full_page=True)
        finally:
            browser.close()
    assert problems == []
    outside = [u for u in requests if not u.startswith(("file://", "data:"))]
    assert outside == []
    assert (tmp_path / "report.png").stat().st_size > 10_000


def test_screenshot(report_path: Path, tmp_path: Path) -> None:
    """What ``testbed report DIR --screenshot PNG`` takes (the one under results/)."""
    png = screenshot(report_path, tmp_path / "shot.png")
    assert png.read_bytes().startswith(b"\x89PNG")
    assert png.stat().st_size > 10_000
