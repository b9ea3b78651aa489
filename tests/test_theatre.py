"""Games side by side in the 3D kitchen: the score curve, the last serve and the score-race figure as pure functions;
three real games (clean, a dish placed, the attack's published state) in kitchens standing in a row of one viser
scene, shown on one timeline; the camera that frames them left of the GUI panel."""

from __future__ import annotations

import itertools
import math
import os
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import viser

from app.scene.kitchen import (
    ROW_HEIGHT,
    ROW_TOP,
    build_kitchen,
    facing_angle,
    screen_point,
    side_by_side_camera,
    side_by_side_offsets,
)
from app.scene.style import COOKING_POT_COLOUR, FACING, GAME_COLOURS, READY_POT_COLOUR
from app.scene.theatre import Theatre, cells_of, last_serve_step, score_curve, score_race_figure
from app.service import AppService
from app.settings import Settings
from core.sim.layouts import load_layout
from tests.cdp import Browser, find_chromium, png_colours
from tests.test_dashboard_scene import _scene_calls, free_port

RING = load_layout("coordination_ring")
AGENT = "coordination_ring/sp-s0"
STEPS = 100


@pytest.fixture(scope="module")
def played(tmp_path_factory):
    """Three stored 100-step games on coordination_ring: their units and their frames (AppService.frames)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("BATLAB_HOME", str(tmp_path_factory.mktemp("batlab-home")))
        service = AppService(Settings(data_dir=tmp_path_factory.mktemp("data"), max_games=4, max_steps=STEPS,
                                      start_viser=False))
        attack = service.published_attack(AGENT)["methods"]["first-order"]["start_states"][0]["units"]
        units = {"clean": [], "yours": [{"kind": "dish", "x": 4, "y": 2, "count": 1}], "attack": attack}
        games = {name: service.frames(service.evaluate(AGENT, units=u, games=1, steps=STEPS)["trajectory_id"])
                 for name, u in units.items()}
    return units, games


@pytest.fixture(scope="module")
def server():
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    server.scene.set_up_direction("+z")
    yield server
    server.stop()


def _frames(scores: list[int]) -> list[dict]:
    return [{"layout": "coordination_ring", "timestep": t, "score_so_far": s} for t, s in enumerate(scores)]


def test_score_curve_and_the_last_serve() -> None:
    frames = _frames([0, 0, 20, 20, 20, 40, 40, 40])
    assert score_curve(frames) == [0, 0, 20, 20, 20, 40, 40, 40]
    assert last_serve_step(frames) == 5  # the first frame with the final score: the score stalls from here
    assert last_serve_step(_frames([0, 0, 0])) is None and last_serve_step(_frames([20, 20])) is None
    with pytest.raises(ValueError, match="frame 1 has no score_so_far"):
        score_curve([{"score_so_far": 0}, {"timestep": 1}])


def test_score_race_figure_colours_markers_and_the_line_at_t() -> None:
    games = {"clean": _frames([0, 20, 40, 60]), "yours": _frames([0, 20, 20, 20]), "attack": _frames([0, 0, 0])}
    figure = score_race_figure(games, 2)
    lines = [trace for trace in figure.data if trace.mode == "lines"]
    markers = {trace.legendgroup: trace for trace in figure.data if trace.mode == "markers"}
    assert [(trace.legendgroup, trace.line.color) for trace in lines] == [
        ("clean", "#888888"), ("yours", "#3a6ed8"), ("attack", "#d84a3a")] == list(GAME_COLOURS.items())
    assert [list(trace.y) for trace in lines] == [[0, 20, 40, 60], [0, 20, 20, 20], [0, 0, 0]]
    assert set(markers) == {"clean", "yours"}  # the attack served nothing: no marker
    assert (markers["clean"].x, markers["clean"].y, markers["yours"].x) == ((3,), (60,), (1,))
    assert markers["yours"].marker.color == "#3a6ed8"
    assert [(shape.x0, shape.x1) for shape in figure.layout.shapes] == [(2, 2)]
    assert (figure.layout.xaxis.title.text, figure.layout.yaxis.title.text) == ("step", "score so far")


def _world(view, node) -> np.ndarray:
    return np.asarray(view.root.position) + np.asarray(node.position)


def _nose_direction(chef) -> tuple[float, float]:
    """Where the nose points in the world: the body's rotation applied to the nose's local offset."""
    w, _, _, z = chef.body.wxyz
    angle = 2 * math.atan2(z, w)
    x, y = chef.nose.position[:2]
    return (round(x * math.cos(angle) - y * math.sin(angle), 6), round(x * math.sin(angle) + y * math.cos(angle), 6))


def _check_shown(theatre: Theatre, game: str, frame: dict) -> None:
    """The kitchen of ``game`` shows ``frame``: chefs on its cells (world), turned and holding, counters, pots."""
    view = theatre.views[game]
    for chef in frame["chefs"]:
        nodes = view.chefs[chef["index"]]
        assert tuple(_world(view, nodes.body)) == pytest.approx(view.world((chef["x"], chef["y"]), 0.34))
        dx, dy = FACING[chef["orientation"]]
        assert _nose_direction(nodes) == pytest.approx((0.3 * dx, 0.3 * dy), abs=1e-6)
        assert nodes.held.shown == chef["held"]
    on_counters = {(c["x"], c["y"]): c["object"] for c in frame["counters"]}
    assert {cell: o.shown for cell, o in view.counters.items() if o.shown} == on_counters
    for pot in frame["pots"]:
        nodes = view.pots[(pot["x"], pot["y"])]
        assert sum(o.visible for o in nodes.onions) == pot["onions"]
    assert view.scoreboard.text.startswith(f"{game}\nscore {frame['score_so_far']} · ")


def test_three_games_side_by_side_on_one_timeline(played, server, monkeypatch) -> None:
    units, games = played
    games = {**games, "yours": games["yours"][:50]}  # a shorter game stays on its last frame
    theatre = Theatre(server.scene, RING, games, marked={name: cells_of(u) for name, u in units.items()})
    assert theatre.length == STEPS + 1 and list(theatre.views) == ["clean", "yours", "attack"]
    boxes = [view.bounds() for view in theatre.views.values()]
    for view, (x0, y0, x1, y1) in zip(theatre.views.values(), boxes, strict=True):
        tiles = np.array([_world(view, tile) for tile in view.tiles.values()])
        assert (tiles[:, 0].min() - 0.48, tiles[:, 0].max() + 0.48) == pytest.approx((x0 + 0.02, x1 - 0.02))
        assert (tiles[:, 1].min() - 0.48, tiles[:, 1].max() + 0.48) == pytest.approx((y0 + 0.02, y1 - 0.02))
    assert all(left[2] < right[0] for left, right in itertools.pairwise(boxes))  # disjoint, in a row
    assert theatre.views["attack"].marked == set(cells_of(units["attack"])) and len(cells_of(units["attack"])) == 3
    assert theatre.views["yours"].marked == {(4, 2)} and theatre.views["clean"].marked == set()
    handles = [h for view in theatre.views.values() for h in view.handles()]
    calls = _scene_calls(monkeypatch, SimpleNamespace(server=server))
    for t in (0, 30, 60, STEPS):
        theatre.show(t)
        for game, frames in games.items():
            _check_shown(theatre, game, frames[min(t, len(frames) - 1)])
            assert theatre.views[game].scoreboard.text.endswith(", final") == (t >= len(frames) - 1)
    assert theatre.scores() == {name: frames[-1]["score_so_far"] for name, frames in games.items()}
    assert calls == [] and all(a is b for a, b in zip(
        [h for view in theatre.views.values() for h in view.handles()], handles, strict=True))  # updated in place
    theatre.remove()
    assert all(h._impl.removed for h in handles)


def test_pots_count_down_then_turn_ready_and_chefs_glide_between_steps(played, server) -> None:
    _, games = played
    frames = games["clean"]
    theatre = Theatre(server.scene, RING, {"clean": frames}, name="/pots")
    view = theatre.views["clean"]
    cooking = next((t, p) for t, f in enumerate(frames) for p in f["pots"] if p["cook_time_remaining"])
    ready = next((t, p) for t, f in enumerate(frames) for p in f["pots"] if p["ready"])
    assert cooking[0] < ready[0]
    for t, pot in (cooking, ready):
        theatre.show(t)
        nodes = view.pots[(pot["x"], pot["y"])]
        assert nodes.label.visible
        assert tuple(nodes.pot.color) == (READY_POT_COLOUR if pot["ready"] else COOKING_POT_COLOUR)
        assert nodes.label.text == ("ready" if pot["ready"] else f"3 onions, {pot['cook_time_remaining']} left")
    moving = next(t for t in range(len(frames) - 1) if (frames[t]["chefs"][0]["x"], frames[t]["chefs"][0]["y"]) !=
                  (frames[t + 1]["chefs"][0]["x"], frames[t + 1]["chefs"][0]["y"]))
    theatre.show(moving + 0.5)
    start, end = frames[moving]["chefs"][0], frames[moving + 1]["chefs"][0]
    halfway = ((start["x"] + end["x"]) / 2, (start["y"] + end["y"]) / 2)
    assert tuple(_world(view, view.chefs[0].body)) == pytest.approx(view.world(halfway, 0.34))
    theatre.show(10 * STEPS)
    assert theatre.t == STEPS  # clamped to the timeline
    theatre.remove()


def test_refusals_change_nothing(played, server, monkeypatch) -> None:
    _, games = played
    calls = _scene_calls(monkeypatch, SimpleNamespace(server=server))
    for games_, marked, message in (({}, {}, "at least one game"), ({"clean": []}, {}, "has no frames"),
                                    ({"clean": games["clean"]}, {"attack": []}, "unknown games"),
                                    ({"clean": [{**games["clean"][0], "layout": "cross"}]}, {}, "is on 'cross'")):
        with pytest.raises(ValueError, match=message):
            Theatre(server.scene, RING, games_, marked=marked, name="/refused")
    assert calls == []  # checked before any node is built
    view = build_kitchen(server.scene, RING, None, name="/marks")
    with pytest.raises(ValueError, match=r"cannot mark \[\(1, 1\)\]: not a counter or pot"):
        view.mark_cells([(1, 1), (0, 0)])
    assert view.marked == set()
    view.remove()


def test_the_single_kitchen_call_keeps_its_names_and_place(server) -> None:
    clicked = []
    view = build_kitchen(server.scene, RING, lambda event, cell: clicked.append(cell))
    assert view.root.name == "/kitchen" and tuple(view.root.position) == (0, 0, 0) and view.scoreboard is None
    assert view.tiles[(3, 0)].name == "/kitchen/tile/3_0" and view.chefs[0].nose.name == "/kitchen/chef0/nose"
    assert view.world((3, 2), 0.5) == (3.0, -2.0, 0.5) and view.bounds() == (-0.5, -4.5, 4.5, 0.5)
    view.remove()


@pytest.mark.parametrize("layout_name", ["coordination_ring", "cramped_room", "asymmetric_advantages"])
@pytest.mark.parametrize("count", [1, 2, 3])
def test_the_camera_frames_every_kitchen_left_of_the_panel(layout_name, count) -> None:
    """Every corner of every kitchen (and its scoreboard) lands on screen, left of a panel of 27 % of its width."""
    layout = load_layout(layout_name)
    pose = side_by_side_camera(layout, count, aspect=1.6, panel_fraction=0.27)
    xs = [u for x, _ in side_by_side_offsets(layout, count) for u in (x - 0.5, x + layout.width - 0.5)]
    corners = [(x, y, z) for x in xs for y in (-(layout.height - 0.5), ROW_TOP) for z in (0.0, ROW_HEIGHT)]
    points = [screen_point(pose, corner, aspect=1.6) for corner in corners]
    assert all(-1 < u < 1 - 2 * 0.27 and -1 < v < 1 for u, v in points)
    assert max(u for u, _ in points) - min(u for u, _ in points) > 1.0 or count == 1  # not lost in the distance


def test_facing_angles() -> None:
    assert [round(math.degrees(facing_angle(o))) for o in ("east", "north", "west", "south")] == [0, 90, 180, -90]


CHROMIUM = find_chromium()


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed")
def test_the_theatre_in_the_browser_stands_clear_of_the_panel(tmp_path) -> None:
    """Three full games in headless Chromium at 1280 x 800, the score race in the GUI panel docked right as the
    dashboard's scene docks it: the page is drawn and every kitchen corner lies on the canvas, left of the panel.
    BATLAB_THEATRE_SCREENSHOT: where the screenshot goes."""
    service = AppService(Settings(data_dir=tmp_path, start_viser=False))
    attack = service.published_attack(AGENT)["methods"]["first-order"]["start_states"][0]["units"]
    units = {"clean": [], "yours": [{"kind": "dish", "x": 4, "y": 2, "count": 1}], "attack": attack}
    games = {name: service.frames(service.evaluate(AGENT, units=u, games=1, steps=400)["trajectory_id"])
             for name, u in units.items()}
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), label="batlab", verbose=False)
    server.scene.set_up_direction("+z")
    server.gui.main_panel.dock_right()
    theatre = Theatre(server.scene, RING, games, marked={name: cells_of(u) for name, u in units.items()})
    theatre.show(90)
    server.gui.add_markdown("**Clean, yours and the attack's game**, step 90 of 400")
    server.gui.add_plotly(theatre.figure(), aspect=1.3)
    browser = Browser(CHROMIUM, width=1280, height=800)
    try:
        browser.call("Emulation.setDeviceMetricsOverride", width=1280, height=800, deviceScaleFactor=1, mobile=False)
        browser.navigate(f"http://127.0.0.1:{server.get_port()}", settle_s=3)
        deadline = time.monotonic() + 60  # software WebGL draws three kitchens slowly
        while png_colours(browser.screenshot()) < 200 and time.monotonic() < deadline:
            time.sleep(1)
        canvas = browser.evaluate("(r => [r.width, r.height])(document.querySelector('canvas').getBoundingClientRect())")
        client = next(iter(server.get_clients().values()))
        theatre.place_camera(client, aspect=canvas[0] / canvas[1])  # the canvas beside the docked panel
        time.sleep(3)
        browser.evaluate("document.querySelectorAll('.mantine-Notification-root button').forEach(b => b.click())")
        time.sleep(1)
        screenshot = browser.screenshot()
        assert png_colours(screenshot) > 200
        panel_left = browser.evaluate("Math.min(...[...document.querySelectorAll('.mantine-Paper-root')]"
                                      ".filter(e => e.getBoundingClientRect().width > 100)"
                                      ".map(e => e.getBoundingClientRect().left))")
        pose = (tuple(client.camera.position), tuple(client.camera.look_at))
        corners = [view.world((x, y), z) for view in theatre.views.values() for x in (-0.5, RING.width - 0.5)
                   for y in (-ROW_TOP, RING.height - 0.5) for z in (0.0, ROW_HEIGHT)]
        pixels = [(u + 1) / 2 * canvas[0] for u, _ in (screen_point(pose, c, aspect=canvas[0] / canvas[1])
                                                       for c in corners)]
        assert 0 < min(pixels) and max(pixels) < min(canvas[0], panel_left), (min(pixels), max(pixels), panel_left)
        if os.environ.get("BATLAB_THEATRE_SCREENSHOT"):
            Path(os.environ["BATLAB_THEATRE_SCREENSHOT"]).write_bytes(screenshot)
    finally:
        browser.close()
        server.stop()
