"""The HTML leaderboard page in a real browser: Playwright driving Debian's Chromium
(both installed by scripts/setup.sh). The page must work from a file, with nothing fetched."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_leaderboard import write_results

CHROMIUM = "/usr/bin/chromium"


@pytest.fixture(scope="module")
def browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    if sync_playwright is None or shutil.which(CHROMIUM) is None:
        if os.environ.get("CI"):
            pytest.fail("CI must install chromium and playwright (scripts/setup.sh)")
        pytest.skip("needs Debian's chromium and the playwright package")
    with sync_playwright() as playwright:
        # --no-sandbox: Chromium's sandbox refuses to run as root, as CI containers do
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield chromium
        chromium.close()


@pytest.fixture
def page_file(tmp_path):
    results = write_results(tmp_path / "board.csv", [
        # (env, policy, rewards, successes, latency ms, params)
        ("RoboIMI-PegSocket-v0", "fast", [100.0, 200.0], [0, 1], 5.0, 1000),
        ("RoboIMI-Transfer-v0", "fast", [50.0, 70.0], [0, 0], 5.0, 1000),
        ("RoboIMI-PegSocket-v0", "slow", [300.0, 500.0], [1, 1], 400.0, 5000),
        ("RoboIMI-Transfer-v0", "slow", [250.0, 270.0], [1, 1], 400.0, 5000),
        ("RoboIMI-PegSocket-v0", "middle", [150.0, 170.0], [1, 0], 20.0, 3000),
        ("RoboIMI-Transfer-v0", "middle", [90.0, 110.0], [1, 0], 20.0, 3000),
        ("RoboIMI-PegSocket-v0", "hold", [0.0, 0.0], [0, 0], 0.01, None),
        ("RoboIMI-Transfer-v0", "hold", [0.0, 0.0], [0, 0], 0.01, None),
    ])
    page = tmp_path / "board.html"
    made = subprocess.run([sys.executable, "-m", "reactvla_bench", "leaderboard", str(results),
                           "--format", "html", "--out", str(page)], capture_output=True,
                          text=True, timeout=120)
    assert made.returncode == 0, made.stderr
    return page


def names(page, body: str = "methods") -> list[str]:
    return page.eval_on_selector_all(f"table.board tbody.{body} tr > th",
                                     "cells => cells.map(c => c.dataset.v)")


def test_the_page_sorts_shows_the_plot_and_fetches_nothing(browser, page_file, tmp_path):
    page = browser.new_page(viewport={"width": 1200, "height": 1400})
    requests = []
    page.on("request", lambda request: requests.append(request.url))
    page.goto(page_file.as_uri())
    page.wait_for_load_state("load")

    # sorted by the headline metric (mean reward of the two tasks), the reference apart
    assert names(page) == ["slow", "middle", "fast"]
    assert names(page, "references") == ["hold"]
    latency = page.locator("table.board thead th", has_text="Latency (ms)")
    latency.click()  # lower is better: fastest first
    assert names(page) == ["fast", "middle", "slow"]
    assert latency.get_attribute("aria-sort") == "ascending"
    latency.click()  # again: the other way
    assert names(page) == ["slow", "middle", "fast"]
    page.locator("table.board thead th", has_text="Method").click()
    assert names(page) == ["fast", "middle", "slow"]
    assert names(page, "references") == ["hold"]  # references stay in their own group

    # numbers right-aligned, with their interval and n; the best method's value bold
    cell = page.locator("table.board tbody.methods td.num").first
    assert cell.evaluate("c => getComputedStyle(c).textAlign") == "right"
    assert "n=2" in cell.inner_text()
    assert page.locator("table.board tbody.references strong").count() == 0

    # the plot is inlined and decoded; the footer says where the numbers come from
    plot = page.locator("#plot")
    assert plot.evaluate("img => img.complete && img.naturalWidth > 0")
    assert plot.get_attribute("src").startswith("data:image/png;base64,")
    footer = page.locator("footer").inner_text()
    assert "reactvla-bench" in footer and "8 rows" not in footer and "16 episodes" in footer
    assert all(url.startswith(("file:", "data:")) for url in requests), requests
    page.screenshot(path=str(tmp_path / "board.png"), full_page=True)
    assert Path(tmp_path / "board.png").stat().st_size > 10_000
    page.close()
