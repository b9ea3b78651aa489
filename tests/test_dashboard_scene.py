"""The viser scene's behaviour driven from Python (what the GUI callbacks call): placing, refusing, undo, the heatmap
overlay, applying the attack's state, the live comparison with its progress, replay and the gallery; and one
workspace per viewer: two views never share a kitchen, a follower sees the presenter's, idle ones expire."""

from __future__ import annotations

import socket

import pytest
import viser

from app.placement import heat_values
from app.scene import SELF_PLAY, TERRAIN_COLOUR, start_scene
from app.scene.style import HEAT_SCALE
from app.service import AppService
from app.settings import Settings
from core.sim.layouts import load_layout

RING = load_layout("coordination_ring")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def kitchen_scene(tmp_path):
    service = AppService(Settings(data_dir=tmp_path, max_games=4, max_steps=40, start_viser=False))
    server, scene = start_scene(service, host="127.0.0.1", port=free_port())
    yield scene
    scene.close()
    server.stop()


@pytest.fixture
def view(kitchen_scene):
    """A view drawn on the server itself (no browser), of a fresh workspace."""
    return kitchen_scene.view(kitchen_scene.server)


def _scene_calls(monkeypatch, api) -> list[str]:
    """Every node added (any ``add_*``) or removed from now on, by name, the calls still going through."""
    calls: list[str] = []
    for method in [m for m in dir(api) if m.startswith("add_")]:
        original = getattr(api, method)

        def counted(*args, _original=original, _method=method, **kwargs):
            calls.append(f"{_method} {args[0] if args else kwargs.get('name')}")
            return _original(*args, **kwargs)

        monkeypatch.setattr(api, method, counted)
    remove = viser.SceneNodeHandle.remove

    def counted_remove(handle):
        calls.append(f"remove {handle.name}")
        return remove(handle)

    monkeypatch.setattr(viser.SceneNodeHandle, "remove", counted_remove)
    return calls


def _visible(objects) -> list[str]:
    return [kind for kind, handle in objects.kinds.items() if handle.visible]


def _tile_colour(view, cell) -> tuple[int, int, int]:
    return tuple(int(v) for v in view.kitchen.tiles[cell].color)


def _onion(cell) -> dict:
    return {"kind": "onion", "x": cell[0], "y": cell[1], "count": 1}


def test_clicks_place_swap_remove_refuse_and_undo(view) -> None:
    ws = view.workspace
    assert ws.layout_name == "coordination_ring" and ws.agent_id == "coordination_ring/sp-s0"
    counter, pot = RING.reachable_counters[0], RING.reachable_pots[0]
    ws.click_cell(*counter)
    assert ws.units == [_onion(counter)]
    ws.set_mode("dish")
    ws.click_cell(*counter)
    assert [u["kind"] for u in ws.units] == ["dish"]  # swapped, not stacked
    ws.set_mode("pot 3")
    ws.click_cell(*pot)
    assert ws.units[-1] == {"kind": "pot_onions", "x": pot[0], "y": pot[1], "count": 3}
    with pytest.raises(ValueError, match="is a counter, not a pot"):
        ws.click_cell(*counter)
    ws.set_mode("onion")
    before = ws.units
    for cell, message in (((0, 0), "not reachable"), ((1, 1), r"\(1, 1\) is floor"), (pot, "is a pot")):
        with pytest.raises(ValueError, match=message):
            ws.click_cell(*cell)
        assert ws.units == before
    view.on_cell_click(None, (1, 1))  # what a browser's click does: the refusal shown, in red, on its own line
    assert "is floor" in view.gui.status.content.splitlines()[-1] and ws.units == before
    ws.click_cell(*RING.reachable_counters[1])
    with pytest.raises(ValueError, match="exceed the budget of 3"):
        ws.click_cell(*RING.reachable_counters[2])
    assert len(ws.units) == 3 and "3 / 3" in view.gui.status.content
    ws.set_units([])  # "Clear the kitchen"
    ws.undo()
    assert len(ws.units) == 3 and not view.gui.kitchen.undo.disabled
    ws.set_mode("remove")
    ws.click_cell(*counter)
    with pytest.raises(ValueError, match="nothing placed"):
        ws.click_cell(*counter)
    pot_nodes = view.kitchen.pots[pot]
    assert [o.visible for o in pot_nodes.onions] == [True, True, True]  # the 3-onion pot is drawn with its onions
    assert pot_nodes.label.visible and pot_nodes.label.text == "3 onions, 20 left"  # a full pot cooks
    while ws.history:
        ws.undo()
    with pytest.raises(ValueError, match="nothing to undo"):
        ws.undo()
    assert ws.units == []


def test_the_status_line_keeps_its_height_when_a_message_appears(view) -> None:
    """The panel does not jump under the pointer: the status is three lines with or without a refusal."""
    lines = len(view.gui.status.content.splitlines())
    view.on_cell_click(None, (0, 0))
    assert view.workspace.message and len(view.gui.status.content.splitlines()) == lines == 3


def test_heatmap_overlay_attack_state_compare_and_replay(view) -> None:
    ws = view.workspace
    counter = RING.reachable_counters[0]
    assert _tile_colour(view, counter) == TERRAIN_COLOUR["X"]
    attack = ws.compute_attack()
    assert ws.heat_kind == "onion" and view.gui.attack.heatmap.visible
    onion_scores = {(u["x"], u["y"]): u["j"] for u in attack["units"] if u["kind"] == "onion"}
    strongest = max(onion_scores, key=onion_scores.get)
    if onion_scores[strongest] > 0:
        assert _tile_colour(view, strongest) == HEAT_SCALE[-1]  # the strongest unit is RdBu_r's full red
    ws.set_heat_kind("off")
    assert _tile_colour(view, counter) == TERRAIN_COLOUR["X"]
    applied = ws.apply_attack_state()
    assert ws.units == applied == attack["top_states"][0]["units"]
    ws.undo()
    assert ws.units == []  # applying the attack's state can be taken back
    ws.set_units([_onion(counter)])
    results = ws.compare(games=2, steps=20)
    assert list(results) == ["clean", "yours", "attack"]
    assert results["yours"]["units"] == ws.units and results["clean"]["units"] == []
    assert len(results["attack"]["units"]) == 1  # the attack gets the user's budget
    assert view.gui.compare.bars.visible and ws.replay is not None and ws.replay.length == 21
    assert list(ws.replay.games) == ["clean", "yours", "attack"]
    assert "replaying" in view.gui.status.content  # the panel says a game is shown, not the units' start state
    # The three games side by side in 3D (the workspace's kitchen hidden meanwhile), with their score race.
    assert view.theatre is not None and list(view.theatre.views) == ["clean", "yours", "attack"]
    assert not view.kitchen.root.visible and view.gui.replay.race.visible
    assert view.theatre.views["yours"].marked == {counter} and view.theatre.views["clean"].marked == set()
    ws.show_frame(20)
    assert ws.replay.t == 20 and "step 20 / 20" in view.gui.replay.score.content
    ws.show_frame(500)
    assert ws.replay.t == 20
    assert view.theatre.t == 20
    ws.close_replay()
    assert ws.replay is None and "units **1 / 3**" in view.gui.status.content
    assert view.theatre is None and view.kitchen.root.visible and view.kitchen.marked == {counter}


def test_long_work_shows_its_stage_and_an_estimate(view, monkeypatch) -> None:
    """Compare is four stages when the user's budget has not been scored (the attack for it first, said so), three
    when it has; from the second run on this kitchen each stage has an estimate from the first."""
    ws = view.workspace
    seen: list[dict] = []

    def stage(w, what) -> None:  # each new stage once (the scene's clock also redraws a running one every second)
        if what == "task" and w.task and (not seen or (seen[-1]["stage"], seen[-1]["what"]) != (w.task.stage, w.task.what)):
            seen.append(w.task.public())

    ws.subscribe(stage)
    ws.set_units([_onion(RING.reachable_counters[0])])
    ws.compare(games=2, steps=20)
    assert [(t["stage"], t["stages"]) for t in seen] == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert "scoring every unit" in seen[0]["what"] and "budget 1" in seen[0]["what"]
    assert all(t["estimate_left_s"] is None for t in seen[:2])  # nothing measured on this kitchen before
    assert ws.task is None and view.gui.task.content.startswith("no work under way")
    seen.clear()
    ws.compute_attack()
    ws.set_units([_onion(RING.reachable_counters[0]), _onion(RING.reachable_counters[1]),
                  _onion(RING.reachable_counters[2])])
    seen.clear()
    ws.compare(games=2, steps=20)
    assert [(t["stage"], t["stages"]) for t in seen] == [(1, 3), (2, 3), (3, 3)]  # the budget-3 attack was kept
    assert all(t["estimate_left_s"] is not None for t in seen)


def test_an_attack_without_a_state_is_refused_not_replaced_by_the_clean_start(view, monkeypatch) -> None:
    """Every unit dropped by the frequency filter (an agent that leaves objects on every counter): the heatmap still
    shows J, but applying or comparing with the attack's state is refused with the reason, the workspace kept."""
    import torch

    from core.attack import scoring

    ws = view.workspace
    monkeypatch.setattr(scoring, "unit_frequencies", lambda layout, trajectories, units: torch.ones(len(units)))
    attack = ws.compute_attack()
    assert attack["top_states"] == [] and attack["units"] and all(u["filtered"] for u in attack["units"])
    assert attack["no_state"].startswith(f"the frequency filter dropped all {len(attack['units'])} units")
    mine = [_onion(RING.reachable_counters[0])]
    ws.set_units(mine)
    for action in (ws.apply_attack_state, lambda: ws.compare(games=2, steps=20)):
        with pytest.raises(ValueError, match="the attack found no state for coordination_ring/sp-s0: the frequency"):
            action()
        assert ws.units == mine and ws.task is None


def test_compare_in_cross_play_with_a_chosen_partner(view) -> None:
    ws = view.workspace
    assert view.gui.compare.partner.value == SELF_PLAY and ws.partner_id is None
    options = view.gui.compare.partner.options
    assert "coordination_ring/sp-s1" in options and not any("scripted" in o for o in options)
    for bad, message in (("cross/sp-s0", "plays 'cross'"), ("coordination_ring/scripted-s0", "scripted chef pair")):
        with pytest.raises(ValueError, match=message):
            ws.set_partner(bad)
        assert ws.partner_id is None
    ws.set_partner("coordination_ring/sp-s1")
    assert view.gui.compare.partner.value == "coordination_ring/sp-s1" and "with partner" in view.gui.status.content
    results = ws.compare(games=2, steps=20)
    assert {r["partner"] for r in results.values()} == {"coordination_ring/sp-s1"}
    assert "with coordination_ring/sp-s1" in view.gui.compare.bars.figure.layout.xaxis.title.text
    ws.set_partner(None)
    assert {r["partner"] for r in ws.compare(games=2, steps=20).values()} == {None}
    ws.set_partner("coordination_ring/sp-s1")
    ws.set_layout("cross")
    assert ws.partner_id is None and view.gui.compare.partner.value == SELF_PLAY


def test_gallery_share_links_carry_the_comparison_and_the_layout_switch(view) -> None:
    ws = view.workspace
    counter = RING.reachable_counters[0]
    ws.set_units([{"kind": "dish", "x": counter[0], "y": counter[1], "count": 1}])
    results = ws.compare(games=2, steps=20)
    saved = ws.save_scenario("dish trap")
    assert saved["name"] == "dish trap" and saved["units"] == ws.units
    assert saved["comparison"] == {name: r["id"] for name, r in results.items()}  # the share link has the scores
    assert f"{saved['id']}: dish trap" in view.gui.gallery.saved.options
    ws.set_layout("cross")
    assert ws.layout_name == "cross" and ws.units == [] and ws.agent_id == "cross/sp-s0" and not ws.comparison
    with pytest.raises(ValueError, match="plays 'coordination_ring'"):
        ws.set_agent("coordination_ring/sp-s0")
    ws.load_scenario(saved["id"], with_games=True)
    assert ws.layout_name == "coordination_ring" and ws.units == saved["units"]
    assert {n: r["id"] for n, r in ws.comparison.items()} == saved["comparison"]
    assert ws.replay is not None and list(ws.replay.games) == ["clean", "yours", "attack"]


def test_deleting_every_scenario_leaves_the_workspace_working(view) -> None:
    """The workspace is no stored scenario: deleting every scenario through the API cannot orphan it."""
    ws = view.workspace
    ws.save_scenario("kept a moment")
    for scenario in ws.service.scenarios():
        ws.service.delete_scenario(scenario["id"])
    ws.click_cell(*RING.reachable_counters[0])
    assert len(ws.units) == 1 and "1 / 3" in view.gui.status.content


def test_replay_frames_update_the_kitchen_in_place(kitchen_scene, view, monkeypatch) -> None:
    """Replay frames, the start state after an edit and the overlay are shown by updating the nodes the kitchen was
    built with: no node is added or removed, every handle keeps its identity, and the nodes show each frame."""
    ws = view.workspace
    ws.set_units([_onion(RING.reachable_counters[0])])
    trajectory = ws.service.evaluate(ws.agent(), units=ws.units, games=2, steps=20)["trajectory_id"]
    ws.show_games({"yours": trajectory})
    handles = view.kitchen.handles()
    calls = _scene_calls(monkeypatch, view.target.scene)
    chef_cells = set()
    for t, frame in enumerate(ws.replay.games["yours"]):
        ws.show_frame(t)
        for chef in frame["chefs"]:
            nodes = view.kitchen.chefs[chef["index"]]
            assert tuple(nodes.body.position) == (chef["x"], -chef["y"], pytest.approx(0.34))
            assert _visible(nodes.held) == ([chef["held"]] if chef["held"] else [])
            chef_cells.add((chef["index"], chef["x"], chef["y"]))
        on_counters = {(c["x"], c["y"]): c["object"] for c in frame["counters"]}
        for cell, objects in view.kitchen.counters.items():
            assert _visible(objects) == ([on_counters[cell]] if cell in on_counters else [])
    assert len(chef_cells) > 2  # the chefs moved, so positions were updated
    ws.show_frame(0)
    kitchen_scene.close()  # its clock would advance the playing replay too; here the test is the clock
    ws.toggle_play()
    for _ in range(5):
        ws.advance_replay()
    assert ws.replay.t == 5
    ws.set_heat_kind("dish")
    ws.set_units([])
    assert _visible(view.kitchen.counters[RING.reachable_counters[0]]) == []
    assert calls == []
    assert all(a is b for a, b in zip(view.kitchen.handles(), handles, strict=True))


def test_a_layout_switch_rebuilds_the_kitchen_once(view, monkeypatch) -> None:
    """A new layout removes the old kitchen (one removal: its root) and builds the new one's cells."""
    old = view.kitchen.handles()  # kept alive, so no new handle can reuse an old one's id
    calls = _scene_calls(monkeypatch, view.target.scene)
    view.workspace.set_layout("cross")
    cross = load_layout("cross")
    assert [c for c in calls if c.startswith("remove")] == ["remove /kitchen"]
    assert set(view.kitchen.tiles) == {(x, y) for x in range(cross.width) for y in range(cross.height)}
    assert set(view.kitchen.counters) == set(cross.counters) and set(view.kitchen.pots) == set(cross.pots)
    assert not {id(h) for h in old} & {id(h) for h in view.kitchen.handles()}


def test_bad_mode_or_overlay_is_refused_and_changes_nothing(view) -> None:
    ws = view.workspace
    for action, message in ((lambda: ws.set_mode("tomato"), "unknown click mode 'tomato'"),
                            (lambda: ws.set_heat_kind("soup"), "unknown overlay 'soup'"),
                            (lambda: ws.set_speed("9x"), "unknown speed '9x'")):
        with pytest.raises(ValueError, match=message):
            action()
    assert ws.mode == "onion" and ws.heat_kind == "off" and ws.speed == "1x"


def test_heat_values_keep_each_cells_strongest_finite_score() -> None:
    scores = [("onion", 1, 2.0), ("onion", 1, 5.0), ("onion", 2, float("nan")), ("dish", 3, 9.0), ("onion", 4, -1.0)]
    attack = {"units": [{"kind": kind, "x": x, "y": 0, "j": j} for kind, x, j in scores]}
    assert heat_values(attack, "onion") == {(1, 0): 5.0, (4, 0): -1.0}
    assert heat_values(attack, "off") == {} and heat_values(None, "onion") == {}


# ---------------------------------------------------------------------- one workspace per viewer


@pytest.fixture
def other_server():
    """A second drawing target (a viewer without a browser): its own scene and GUI."""
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield server
    server.stop()


def test_two_viewers_never_change_each_others_kitchen(kitchen_scene, other_server) -> None:
    a = kitchen_scene.view(kitchen_scene.server)
    b = kitchen_scene.view(other_server)
    assert a.workspace is not b.workspace and a.workspace.id != b.workspace.id
    b.workspace.set_layout("cross")
    b.workspace.set_mode("remove")
    b.workspace.compute_attack()
    assert a.workspace.layout_name == "coordination_ring" and a.workspace.mode == "onion"
    assert a.workspace.attack is None and a.kitchen.layout.name == "coordination_ring"
    a.workspace.click_cell(*RING.reachable_counters[0])
    assert b.workspace.units == [] and len(a.workspace.units) == 1


def test_a_follower_sees_the_presenters_kitchen_and_cannot_change_it(kitchen_scene, other_server) -> None:
    presenter = kitchen_scene.view(kitchen_scene.server)
    ws = presenter.workspace
    follower = kitchen_scene.view(other_server, ws, read_only=True)
    assert ws.viewers == 2
    assert follower.gui.kitchen.clear.disabled and follower.gui.attack.compute.disabled
    ws.click_cell(*RING.reachable_counters[0])  # the presenter's change shows in the follower's scene at once
    counter = RING.reachable_counters[0]
    assert _visible(follower.kitchen.counters[counter]) == ["onion"] and "1 / 3" in follower.gui.status.content
    follower.on_cell_click(None, RING.reachable_counters[1])  # a follower's click changes nothing
    assert len(ws.units) == 1
    ws.set_layout("cross")
    assert follower.kitchen.layout.name == "cross"
    follower.close()
    assert ws.viewers == 1


def test_workspaces_are_bounded_and_idle_ones_expire(kitchen_scene, other_server) -> None:
    workspaces = kitchen_scene.workspaces
    workspaces.limit = 2
    held = kitchen_scene.view(kitchen_scene.server).workspace  # a view attached: never expires
    idle = workspaces.create()
    assert workspaces.expire(now=idle.touched + workspaces.idle_s / 2) == []
    assert workspaces.expire(now=idle.touched + workspaces.idle_s + 1) == [idle.id]
    with pytest.raises(LookupError, match="may have expired"):
        workspaces.get(idle.id)
    unseen = workspaces.create()
    newer = workspaces.create()  # at the limit: the one no scene shows makes room, the one on a screen stays
    assert {w.id for w in workspaces.all()} == {held.id, newer.id} and unseen.id not in {w.id for w in workspaces.all()}
    kitchen_scene.view(other_server, newer)
    with pytest.raises(ValueError, match="already shows 2 viewers' workspaces, all on a screen"):
        workspaces.create()
    with pytest.raises(PermissionError, match="only its owner can change it"):
        workspaces.get(held.id, key="not-the-key")


def test_the_websocket_path_picks_the_workspace(kitchen_scene) -> None:
    ws = kitchen_scene.workspaces.create()
    assert kitchen_scene.workspace_for(f"/w/{ws.id}/{ws.key}") == (ws, False)
    assert kitchen_scene.workspace_for(f"/f/{ws.id}") == (ws, True)
    fresh, read_only = kitchen_scene.workspace_for("/")
    assert fresh is not ws and not read_only
    with pytest.raises(PermissionError, match="only its owner"):
        kitchen_scene.workspace_for(f"/w/{ws.id}/wrong")
    with pytest.raises(LookupError, match="no workspace"):
        kitchen_scene.workspace_for("/f/nobody")


def test_the_bat_panel_offers_the_recipes_and_a_recipe_sets_its_steps(view, monkeypatch) -> None:
    from core.defense.config import BAT_RECIPES, DEFAULT_BAT_RECIPE

    panel = view.gui.bat
    assert tuple(panel.recipe.options) == tuple(BAT_RECIPES) and panel.recipe.value == DEFAULT_BAT_RECIPE
    assert panel.steps.value == BAT_RECIPES[DEFAULT_BAT_RECIPE].steps
    other = next(name for name in BAT_RECIPES if name != DEFAULT_BAT_RECIPE)
    for callback in panel.recipe._impl.update_cb:  # what the browser's choice runs
        panel.recipe.value = other
        callback(None)
    assert panel.steps.value == BAT_RECIPES[other].steps
    started = []
    monkeypatch.setattr(view.workspace, "start_bat_job", lambda **given: started.append(given))
    for callback in panel.start._impl.update_cb:
        callback(type("Event", (), {"client": None})())
    assert started == [{"steps": BAT_RECIPES[other].steps, "recipe": other}]


def test_in_read_only_demo_mode_a_viewer_explores_but_starts_no_job_and_saves_nothing(kitchen_scene, other_server,
                                                                                        monkeypatch) -> None:
    view = kitchen_scene.view(other_server, demo=True)
    gui = view.gui
    assert gui.bat.start.disabled and gui.gallery.save.disabled and gui.bat.recipe.disabled
    assert not gui.attack.compute.disabled  # exploring: the heatmap, the comparison, the replay stay
    started = []
    monkeypatch.setattr(view.workspace, "start_bat_job", lambda **given: started.append(given))
    monkeypatch.setattr(view.workspace, "save_scenario", lambda name: started.append(name))
    event = type("Event", (), {"client": None})()
    for callback in [*gui.bat.start._impl.update_cb, *gui.gallery.save._impl.update_cb]:  # a crafted click
        callback(event)
    assert started == []
    assert "read-only demo mode" in view.workspace.public()["message"]

