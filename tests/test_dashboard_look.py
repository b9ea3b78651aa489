"""What a newcomer sees, in headless Chromium on ``batlab serve``: the API docs render without a network, and the
landing page at 1280x800 and 1920x1080 has no panel over another, no chart label or button cut off, a "Start here"
strip and the meaning of J and "true drop" one click away.

Screenshots go to BATLAB_LOOK_SCREENSHOTS (a folder) when that is set; CI turns a missing Chromium into a failure
as for tests/test_dashboard_browser.py.
"""

from __future__ import annotations

import json
import os
import time
import urllib.request
from pathlib import Path

import pytest

from tests.cdp import Browser, element_boxes, find_chromium, overlaps, png_colours, serving, sticking_out

CHROMIUM = find_chromium()
if CHROMIUM is None and os.environ.get("BATLAB_CI_BROWSER"):
    raise RuntimeError("BATLAB_CI_BROWSER is set but no chromium is installed")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed")

AGENT = "coordination_ring/sp-s0"  # has published attack results, so its chart is drawn
PARTNER = "coordination_ring/bat_fcp-s0"  # a long "agent + partner" cell in the jobs table
CHARTS = ("#agent-chart", "#published-chart", "#eval-chart")
SIZES = ((1280, 800), (1920, 1080))


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    with serving(tmp_path_factory.mktemp("look")) as urls:
        yield urls


def _post(url: str, body: dict) -> dict:
    request = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                     headers={"Content-Type": "application/json"})
    return json.loads(urllib.request.urlopen(request, timeout=120).read())


def _get(url: str):
    return json.loads(urllib.request.urlopen(url, timeout=10).read())


# The one URL off the server: ReDoc's bundle hard-codes the logo of its "API docs by Redocly" footer link and hides
# the image when it cannot be fetched (no option turns it off); nothing the page needs
REDOC_FOOTER_LOGO = "https://cdn.redoc.ly/redoc/logo-mini.svg"


def _off_server(urls: list[str], base: str) -> list[str]:
    return [u for u in urls if not u.startswith(base + "/") and u != REDOC_FOOTER_LOGO]


@pytest.mark.slow
def test_api_docs_render_without_a_network(served) -> None:
    base, _ = served
    browser = Browser(CHROMIUM, width=1280, height=800, offline=True)
    try:
        browser.call("Network.enable")
        browser.navigate(f"{base}/docs", settle_s=0.5)
        assert browser.wait_for("typeof SwaggerUIBundle === 'function'", timeout_s=20)
        operations = browser.wait_for("document.querySelectorAll('.opblock').length", timeout_s=20)
        assert operations >= 10 and "/api/scenarios" in browser.evaluate("document.body.innerText")
        browser.navigate(f"{base}/redoc", settle_s=0.5)
        assert browser.wait_for("document.body.innerText.includes('Create Scenario')", timeout_s=30)
        requested = browser.requested_urls()
        assert f"{base}/static-docs/swagger-ui-bundle.js" in requested and _off_server(requested, base) == []
    finally:
        browser.close()


def _landing_page_problems(browser: Browser) -> list[str]:
    """Everything wrong with the page's geometry as laid out now, as text."""
    boxes = element_boxes(browser, ["header", "#start", "#side > .card", "#viser"])
    assert {"header", "#start", "#side > .card", "#side > .card[5]", "#viser"} <= set(boxes)
    problems = [f"{a} overlaps {b}" for a, b in overlaps(boxes)]
    problems += [f"{a} overlaps {b}" for a, b in overlaps(element_boxes(browser, ["header", "#start", "#side",
                                                                                  "#scene"]))]
    problems += sticking_out(browser, "#side", ":scope > .card", horizontally_only=True)  # #side scrolls down
    problems += sticking_out(browser, "#scene", "#viser")
    for chart in CHARTS:  # every label, tick and title inside its chart's box
        problems += sticking_out(browser, chart, ".main-svg text")
    problems += sticking_out(browser, ".card", "#jobs button")
    problems += sticking_out(browser, "#start", "li, summary")
    return problems


@pytest.mark.slow
def test_landing_page_at_two_window_sizes_has_nothing_over_or_out_of_its_panel(served) -> None:
    base, viser_url = served
    assert viser_url
    # What fills every chart and the jobs table: a stored game (the gallery's chart), and evaluation jobs with a
    # long "agent + partner" cell and a resume button (the button that was cut off): the first, a tiny one, holds
    # the only job slot while the two behind it are cancelled in the queue.
    scenario = _post(f"{base}/api/scenarios", {"layout": "coordination_ring", "name": "clean kitchen"})
    for partner in (None, PARTNER):  # the cross-play game's long label ("#2 ... + ...") was cut off
        _post(f"{base}/api/evaluations", {"agent": AGENT, "partner": partner, "scenario_id": scenario["id"],
                                          "games": 2, "steps": 20})
    jobs = [_post(f"{base}/api/jobs/evaluations", {"agent": AGENT, "partner": PARTNER, "games": 2, "steps": 20})
            for _ in range(3)]
    for job in jobs[1:]:
        assert _post(f"{base}/api/jobs/{job['id']}/cancel", {})["status"] == "cancelled"
    deadline = time.monotonic() + 90
    while {j["status"] for j in _get(f"{base}/api/jobs")} - {"done", "cancelled"} and time.monotonic() < deadline:
        time.sleep(0.3)
    browser = Browser(CHROMIUM, width=1280, height=800)
    try:
        # The iframe's box is the page's; what viser draws inside it is the scene's own tests' business
        browser.hold_workers()
        for width, height in SIZES:
            browser.set_viewport(width, height)
            browser.navigate(f"{base}/#scenario={scenario['id']}", settle_s=0.5)
            browser.evaluate(f"(() => {{ const s = document.getElementById('agent'); s.value = '{AGENT}'; "
                             "s.onchange(); })()")
            for chart in CHARTS:
                browser.wait_for(f"!!document.querySelector('{chart} .main-svg')", timeout_s=30)
            assert browser.wait_for("document.querySelectorAll('#jobs [data-resume]').length") == 2
            time.sleep(0.5)  # plotly's automargin redraw
            assert browser.evaluate("[innerWidth, innerHeight]") == [width, height]
            assert _landing_page_problems(browser) == [], (width, height)
            steps = browser.evaluate("[...document.querySelectorAll('#start li')].map(e => e.textContent)")
            assert len(steps) == 3 and "kitchen and an agent" in steps[0] and "Compute attack heatmap" in steps[1]
            _save(browser, f"landing-{width}x{height}.png")
        # J and the true drop, one click away; the open glossary pushes the panels down, it covers none of them
        browser.set_viewport(1280, 800)
        summary = element_boxes(browser, ["#glossary summary"])["#glossary summary"]
        browser.click((summary.left + summary.right) / 2, (summary.top + summary.bottom) / 2)
        assert browser.wait_for("document.getElementById('glossary').open", timeout_s=5)
        glossary = browser.evaluate("document.getElementById('glossary').innerText")
        assert "J, the first-order attack score" in glossary and "True drop" in glossary
        assert _landing_page_problems(browser) == []
        _save(browser, "landing-1280x800-glossary.png")
    finally:
        browser.close()


def _save(browser: Browser, name: str) -> None:
    screenshot = browser.screenshot()
    assert png_colours(screenshot) > 100
    if os.environ.get("BATLAB_LOOK_SCREENSHOTS"):
        folder = Path(os.environ["BATLAB_LOOK_SCREENSHOTS"])
        folder.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(screenshot)
