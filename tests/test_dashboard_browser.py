"""End to end in a real browser: ``batlab serve`` on free ports, the landing page and the viser scene in headless
Chromium (over the DevTools protocol), a click on a counter, and the server's scenario changing.

Skipped only where Chromium is absent; CI installs Debian's chromium, and there the test must run (BATLAB_CI_BROWSER
set by .ci/run turns the skip into a failure). The landing page's screenshot is written to BATLAB_SCREENSHOT when
that is set (the README's screenshot comes from here).
"""

from __future__ import annotations

import json
import os
import time
import urllib.parse
import urllib.request
from pathlib import Path

import pytest

from core.sim.layouts import load_layout
from tests.cdp import Browser, find_chromium, png_colours, serving

CHROMIUM = find_chromium()
if CHROMIUM is None and os.environ.get("BATLAB_CI_BROWSER"):
    raise RuntimeError("BATLAB_CI_BROWSER is set but no chromium is installed")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed")


def _get(url: str):
    return json.loads(urllib.request.urlopen(url, timeout=10).read())


@pytest.fixture
def server(tmp_path):
    with serving(tmp_path) as urls:
        yield urls


def _post(url: str, body: dict, headers: dict | None = None):
    request = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                     headers={"Content-Type": "application/json", **(headers or {})})
    return json.loads(urllib.request.urlopen(request, timeout=30).read())


def _workspace_units(base: str, workspace_id: str) -> list[dict]:
    return _get(f"{base}/api/workspaces/{workspace_id}")["units"]


def _scene_url(viser_url: str, path: str) -> str:
    """The scene as the landing page embeds it: its WebSocket on ``path`` (/w/<id>/<key> or /f/<id>)."""
    return f"{viser_url}/?websocket={urllib.parse.quote(viser_url.replace('http', 'ws', 1) + path, safe='')}"


@pytest.mark.slow
def test_click_a_counter_in_the_browser_changes_the_scenario(server) -> None:
    base, viser_url = server
    assert viser_url and viser_url.startswith("http://127.0.0.1:")
    browser = Browser(CHROMIUM, width=1400, height=900)
    workspace = _post(f"{base}/api/workspaces", {})
    try:
        browser.navigate(_scene_url(viser_url, f"/w/{workspace['id']}/{workspace['key']}"), settle_s=5)
        assert browser.evaluate("document.querySelectorAll('canvas').length") >= 1
        assert png_colours(browser.screenshot()) > 50
        assert _workspace_units(base, workspace["id"]) == []
        assert _get(f"{base}/api/workspaces/{workspace['id']}")["viewers"] == 1  # the scene joined the workspace
        width, height = browser.evaluate("[window.innerWidth, window.innerHeight]")
        # The kitchen sits left of the centre (the GUI panel is on the right): sweep clicks over that region
        # until one lands on a reachable counter (floor and unreachable counters change nothing).
        placed = []
        for fy in (0.30, 0.40, 0.50, 0.60, 0.70, 0.35, 0.45, 0.55, 0.65):
            for fx in (0.26, 0.32, 0.38, 0.44, 0.50, 0.56):
                browser.click(width * fx, height * fy)
                time.sleep(0.4)
                placed = _workspace_units(base, workspace["id"])
                if placed:
                    break
            if placed:
                break
        assert len(placed) == 1 and placed[0]["kind"] == "onion"  # the GUI's default click mode
        # The GUI's "Compute attack heatmap" button (a DOM click on viser's panel) runs the attack in the server,
        # which then lists it among its cached attacks (GET never computes one).
        assert _get(f"{base}/api/attacks") == []
        clicked = browser.evaluate("""(() => { const b = [...document.querySelectorAll('button')]
            .find(e => e.textContent.includes('Compute attack heatmap')); if (b) b.click(); return !!b; })()""")
        assert clicked
        # The full-budget attack; it took 152 s on this 2-core machine while other test runs shared it.
        deadline = time.monotonic() + 300
        while not _get(f"{base}/api/attacks") and time.monotonic() < deadline:
            time.sleep(1)
        assert [a["agent"] for a in _get(f"{base}/api/attacks")] == ["coordination_ring/sp-s0"]
        time.sleep(2)  # the overlay and the GUI heatmap reach the browser
        browser.navigate(base + "/", settle_s=8)
        assert browser.evaluate("document.getElementById('viser').src").startswith(viser_url)
        assert browser.evaluate("!!document.querySelector('#agent-chart .main-svg')")  # plotly drew the chart
        # The selected agent's published attack results: bars, and its strongest state one click from the gallery.
        agent = "coordination_ring/sp-s0"  # attacked by the queue spec (its document is committed)
        browser.evaluate(f"(() => {{ const s = document.getElementById('agent'); s.value = '{agent}'; s.onchange(); }})()")
        deadline = time.monotonic() + 20
        while (not browser.evaluate("!!document.querySelector('#published-chart .main-svg')")
               and time.monotonic() < deadline):
            time.sleep(0.3)
        assert browser.evaluate("!!document.querySelector('#published-chart .main-svg')")
        assert browser.evaluate("document.querySelector('[data-publish]').click() === undefined")
        deadline = time.monotonic() + 20
        while not browser.evaluate("location.hash").startswith("#scenario=") and time.monotonic() < deadline:
            time.sleep(0.3)
        scenario_id = int(browser.evaluate("location.hash").split("=")[1])
        published = _get(f"{base}/api/results/attacks/{agent}")["methods"]["first-order"]["start_states"][0]
        scenario = _get(f"{base}/api/scenarios/{scenario_id}")
        assert scenario["name"] == f"ours #1 against {agent} (published)" and scenario["units"] == published["units"]
        _screenshot(browser, "BATLAB_SCREENSHOT")
    finally:
        browser.close()


@pytest.mark.slow
def _screenshot(browser: Browser, env_var: str) -> None:
    """The page as drawn is not blank (over 100 colours), saved where ``env_var`` says when it is set."""
    screenshot = browser.screenshot()
    assert png_colours(screenshot) > 100
    if os.environ.get(env_var):
        Path(os.environ[env_var]).write_bytes(screenshot)


def _overcooked_game(layout_name: str) -> dict:
    """A 30-step random game on ``layout_name`` as an overcooked_ai trajectory."""
    from core.agents.policy import RandomPolicy
    from core.eval import evaluate
    from core.sim.trajectory_files import trajectory_to_overcooked

    layout = load_layout(layout_name)
    game = evaluate(RandomPolicy(0), layout, games=1, steps=30, record=True).recorded
    return trajectory_to_overcooked(layout, game.states, game.actions, game.rewards)


def test_upload_an_onnx_agent_and_a_layout_file_in_the_page(server, tmp_path) -> None:
    """The page's forms: an ONNX agent and an overcooked_ai .layout file uploaded land in the pickers; the grid
    editor lists a drawn grid's problems. BATLAB_IMPORTS_SCREENSHOT: where the screenshot of this UI goes."""
    from tests.test_dashboard_imports import LAYOUT_FILE, onnx_bytes, small_network

    base, _ = server
    (tmp_path / "policy.onnx").write_bytes(onnx_bytes(small_network("cramped_room"), tmp_path))
    (tmp_path / "wide_room.layout").write_text(LAYOUT_FILE)
    (tmp_path / "game.json").write_text(json.dumps(_overcooked_game("cramped_room")))
    browser = Browser(CHROMIUM, width=1280, height=800)
    try:
        browser.call("Emulation.setDeviceMetricsOverride", width=1280, height=800, deviceScaleFactor=1, mobile=False)
        browser.navigate(base + "/", settle_s=3)
        browser.wait_for("document.getElementById('agent-layout').options.length > 5")
        browser.evaluate("document.getElementById('agent-layout').value = 'cramped_room'")
        browser.evaluate("document.getElementById('agent-name').value = 'browser-onnx'")
        browser.set_files("#agent-file", [str(tmp_path / "policy.onnx")])
        browser.evaluate("document.getElementById('agent-form').requestSubmit()")
        message = browser.wait_for("(t => t.startsWith('imported') || t.startsWith('refused') ? t : '')"
                                     "(document.getElementById('agent-message').textContent)")
        assert message.startswith("imported cramped_room/browser-onnx (onnx)"), message
        assert browser.evaluate("document.getElementById('layout').value") == "cramped_room"
        agent_options = browser.evaluate("[...document.getElementById('agent').options].map(o => o.value)")
        assert "cramped_room/browser-onnx" in agent_options
        assert browser.evaluate("document.getElementById('agent').value") == "cramped_room/browser-onnx"
        browser.set_files("#layout-file", [str(tmp_path / "wide_room.layout")])
        browser.evaluate("document.getElementById('layout-form').requestSubmit()")
        message = browser.wait_for("(t => t.startsWith('imported') || t.startsWith('refused') ? t : '')"
                                     "(document.getElementById('layout-message').textContent)")
        assert message.startswith("imported wide_room (6×4)"), message
        for picker in ("layout", "agent-layout", "editor-from"):
            assert "wide_room" in browser.evaluate(f"[...document.getElementById('{picker}').options].map(o => o.value)")
        assert "wide_room/scripted-s0" in browser.evaluate("[...document.getElementById('agent').options].map(o => o.value)")
        assert {"cramped_room/browser-onnx", "wide_room/scripted-s0"} <= {a["id"] for a in _get(f"{base}/api/agents")}
        # An overcooked_ai trajectory uploaded is stored and replayed.
        browser.set_files("#trajectory-file", [str(tmp_path / "game.json")])
        browser.evaluate("document.getElementById('trajectory-form').requestSubmit()")
        message = browser.wait_for("(t => t.startsWith('stored') || t.startsWith('refused') ? t : '')"
                                     "(document.getElementById('trajectory-message').textContent)")
        assert message.startswith("stored as game") and "(cramped_room, 30 steps)" in message, message
        browser.wait_for("!document.getElementById('replay-controls').hidden")
        # The grid editor: a blank 7x5 grid with a pot, an onion dispenser and chef 1 painted lists what is missing.
        for brush, x, y in (("P", 3, 0), ("O", 0, 2), ("1", 2, 2)):
            browser.evaluate(f"""(() => {{ document.querySelector('[data-brush="{brush}"]').click();
                const cell = document.querySelector('#editor-grid .cell[data-x="{x}"][data-y="{y}"]');
                cell.dispatchEvent(new MouseEvent('mousedown', {{ bubbles: true }}));
                document.dispatchEvent(new MouseEvent('mouseup')); }})()""")
        problems = "[...document.querySelectorAll('#editor-problems li')].map(l => l.textContent)"
        browser.wait_for(f"{problems}.filter(t => t.includes('chef start')).length === 1")  # checked as drawn
        assert [p.split(" (")[0] for p in browser.evaluate(problems)] == [
            "missing chef start '2'", "no dish dispenser", "no serving window"]
        assert browser.evaluate("document.getElementById('editor-save').disabled")
        browser.evaluate("document.getElementById('editor').scrollIntoView({block: 'end'})")
        time.sleep(1)
        _screenshot(browser, "BATLAB_IMPORTS_SCREENSHOT")
    finally:
        browser.close()
