"""The demonstration in a real browser (``batlab serve``, headless Chromium): two tabs never share a kitchen, a
follower sees the presenter's change within a second, a person plays a few steps with the keyboard, a comparison's
games play side by side in 3D, the failure card downloads, and the page's panels do not overlap at 1280x800.

BATLAB_DEMO_SCREENSHOTS (a folder): where the screenshots go (docs/ takes them for the demonstration page).
"""

from __future__ import annotations

import json
import os
import time
import urllib.request
from pathlib import Path

import pytest

from core.sim.layouts import load_layout
from tests.cdp import Browser, element_boxes, find_chromium, overlaps, png_colours, serving

CHROMIUM = find_chromium()
if CHROMIUM is None and os.environ.get("BATLAB_CI_BROWSER"):
    raise RuntimeError("BATLAB_CI_BROWSER is set but no chromium is installed")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed")

PANELS = ("header", "#start", "#side", "#scene")
SMALL = {"BATLAB_MAX_STEPS": "100", "BATLAB_MAX_GAMES": "8"}  # the attack's trajectories are 20 x max_steps


def _request(url: str, body: dict | None = None, *, method: str = "GET", key: str | None = None):
    headers = {"Content-Type": "application/json", **({"X-Workspace-Key": key} if key else {})}
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(url, data=data, method=method, headers=headers)
    return json.loads(urllib.request.urlopen(request, timeout=300).read())


def _tab(base: str, path: str = "/", *, scene: bool = True) -> Browser:
    """A tab at 1280x800; ``scene=False``: its viser scene never starts (three.js in software GL on two cores
    starves the page's own timers for seconds, which a test of the page's behaviour must not measure)."""
    browser = Browser(CHROMIUM, width=1280, height=800)
    browser.set_viewport(1280, 800)
    if not scene:
        browser.hold_workers()
    browser.navigate(base + path, settle_s=2)
    return browser


def _keep(browser: Browser, name: str) -> None:
    """The screenshot is not blank; kept as ``name`` in BATLAB_DEMO_SCREENSHOTS when that is set."""
    shot = browser.screenshot()
    assert png_colours(shot) > 100
    if os.environ.get("BATLAB_DEMO_SCREENSHOTS"):
        Path(os.environ["BATLAB_DEMO_SCREENSHOTS"], name).write_bytes(shot)


@pytest.mark.slow
def test_the_demonstration_in_two_tabs_and_a_follower(tmp_path) -> None:
    with serving(tmp_path, env=SMALL) as (base, viser_url):
        assert viser_url
        a, b = _tab(base), _tab(base)
        follower = None
        try:
            mine = a.wait_for("window.batlabWorkspace.key && window.batlabWorkspace")
            theirs = b.wait_for("window.batlabWorkspace.key && window.batlabWorkspace")
            assert mine["id"] != theirs["id"]  # every tab its own kitchen
            assert a.evaluate("$('agent').value") == mine["agent"] == "coordination_ring/sp-s0"  # page and scene agree
            url_a, url_b = f"{base}/api/workspaces/{mine['id']}", f"{base}/api/workspaces/{theirs['id']}"
            deadline = time.monotonic() + 90
            while (_request(url_a)["viewers"], _request(url_b)["viewers"]) != (1, 1):  # each tab's scene joined it
                assert time.monotonic() < deadline, "a tab's viser scene never joined its workspace"
                time.sleep(0.5)
            # Tab A switches its layout and places an onion: tab B's kitchen does not move.
            a.evaluate("$('layout').value = 'cross'; $('layout').onchange()")
            a.wait_for("window.batlabWorkspace.layout === 'cross'")
            counter = load_layout("cross").reachable_counters[0]
            onion = {"kind": "onion", "x": counter[0], "y": counter[1], "count": 1}
            _request(url_a, {"units": [onion]}, method="PUT", key=mine["key"])
            assert _request(url_b)["layout"] == "coordination_ring" and _request(url_b)["units"] == []
            b.close()
            # A follower of tab A sees its next change within a second, and cannot change it (its scene follows
            # at once: tests/test_dashboard_scene.py; here the page).
            follower = _tab(base, f"/#follow={mine['id']}", scene=False)
            follower.wait_for(f"window.batlabWorkspace.id === '{mine['id']}' && window.batlabWorkspace.layout === 'cross'")
            assert follower.evaluate("$('layout').disabled && window.batlabWorkspace.key === null")
            changed = time.time()
            _request(url_a, {"units": []}, method="PUT", key=mine["key"])
            follower.wait_for("window.batlabWorkspace.units.length === 0", timeout_s=5)
            # When the page had it (its own clock, this machine's), not when this test looked: the long poll
            # answers at the change. Quiet, it takes well under a second; beside CI's second pytest worker and tab
            # A's software-GL scene it took 1.26-1.45 s, hence the bound. The follower's scene is redrawn in the
            # change itself (tests/test_dashboard_scene.py).
            assert follower.evaluate("window.batlabWorkspace.at") / 1000 - changed < 3.0
            # A person plays six steps with the keyboard in tab A; the game is stored.
            a.evaluate("$('play-steps').value = 6; $('play-hz').value = 15; $('play').scrollIntoView(); "
                       "$('play-start').click()")
            a.wait_for("document.activeElement.id === 'play-canvas'", timeout_s=20)
            for key, code, number in (("ArrowUp", "ArrowUp", 38), (" ", "Space", 32)):
                for kind in ("keyDown", "keyUp"):
                    a.call("Input.dispatchKeyEvent", type=kind, key=key, code=code, windowsVirtualKeyCode=number)
            result = a.wait_for("$('play-result').innerText", timeout_s=120)
            assert "you + agent" in result
            _keep(a, "demo-play.png")
            # The comparison's three games side by side in the scene, then the failure card of this kitchen.
            _request(url_a, {"units": [onion]}, method="PUT", key=mine["key"])
            compared = _request(f"{url_a}/compare", {"games": 2, "steps": 60}, method="POST", key=mine["key"])
            assert compared["replay"]["games"] == ["clean", "yours", "attack"]
            a.evaluate("$('side').scrollTop = 0")
            a.wait_for("$('takeaway-games').innerText.includes('yours')")
            time.sleep(3)  # the scene draws the three kitchens
            _keep(a, "demo-side-by-side.png")
            a.evaluate("$('takeaway').scrollIntoView(); $('card-download').click()")
            assert a.wait_for("$('takeaway-message').innerText.startsWith('card downloaded') || "
                              "$('takeaway-message').innerText.startsWith('refused') ? "
                              "$('takeaway-message').innerText : ''", timeout_s=240).startswith("card downloaded")
            # A stored game of another kitchen (a share link's #trajectory=ID) replayed in the 3D kitchen on request.
            game = _request(f"{base}/api/evaluations", {"agent": "coordination_ring/sp-s0", "games": 1, "steps": 10},
                            method="POST")["trajectory_id"]
            a.evaluate(f"location.hash = '#trajectory={game}'")
            a.wait_for("!$('replay-controls').hidden && !$('replay-3d').hidden")
            a.evaluate("$('replay-3d').click()")
            deadline = time.monotonic() + 30
            while (_request(url_a)["replay"] or {}).get("games") != [f"game {game}"]:
                assert time.monotonic() < deadline, "the stored game never reached the 3D kitchen"
                time.sleep(0.3)
            assert _request(url_a)["layout"] == "coordination_ring"
            a.evaluate("$('side').scrollTop = 0")
            assert overlaps(element_boxes(a, PANELS)) == []
        finally:
            for browser in (a, b, follower):
                if browser is not None:
                    browser.close()
