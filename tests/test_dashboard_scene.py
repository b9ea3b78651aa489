"""The viser scene's behaviour driven from Python (what the GUI callbacks call): placing, refusing, the heatmap
overlay, applying the attack's state, the live comparison, replay and the gallery."""

from __future__ import annotations

import socket

import pytest
import viser

from app.scene import SELF_PLAY, TERRAIN_COLOUR, start_scene
from app.scene.state import heat_values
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
def scene(tmp_path):
    service = AppService(Settings(data_dir=tmp_path, max_games=4, max_steps=40, start_viser=False))
    server, kitchen = start_scene(service, host="127.0.0.1", port=free_port())
    yield kitchen
    kitchen.close()
    server.stop()


def _scene_calls(monkeypatch, scene) -> list[str]:
    """Every node added (any ``add_*``) or removed from now on, by name, the calls still going through."""
    calls: list[str] = []
    api = scene.server.scene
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


def _tile_colour(scene, cell) -> tuple[int, int, int]:
    return tuple(int(v) for v in scene.view.tiles[cell].color)


def test_clicks_place_swap_remove_and_refuse(scene) -> None:
    assert scene.state.layout_name == "coordination_ring" and scene.state.agent_id == "coordination_ring/sp-s0"
    counter, pot = RING.reachable_counters[0], RING.reachable_pots[0]
    assert scene.click_cell(*counter) and scene.units == [{"kind": "onion", "x": counter[0], "y": counter[1],
                                                           "count": 1}]
    scene.set_mode("dish")
    assert scene.click_cell(*counter) and [u["kind"] for u in scene.units] == ["dish"]  # swapped, not stacked
    scene.set_mode("pot 3")
    assert scene.click_cell(*pot) and scene.units[-1] == {"kind": "pot_onions", "x": pot[0], "y": pot[1], "count": 3}
    assert not scene.click_cell(*counter) and "is not a pot" in scene.state.message
    scene.set_mode("onion")
    before = scene.units
    assert not scene.click_cell(0, 0) and "not reachable" in scene.state.message and scene.units == before
    assert scene.click_cell(*RING.reachable_counters[1])
    assert not scene.click_cell(*RING.reachable_counters[2]) and "exceed the budget of 3" in scene.state.message
    assert len(scene.units) == 3 and "3 / 3" in scene.gui.status.content
    scene.set_mode("remove")
    assert scene.click_cell(*counter) and len(scene.units) == 2
    assert not scene.click_cell(*counter) and "nothing placed" in scene.state.message
    pot_nodes = scene.view.pots[pot]
    assert [o.visible for o in pot_nodes.onions] == [True, True, True]  # the 3-onion pot is drawn with its onions
    assert pot_nodes.label.visible and pot_nodes.label.text == "3 onions, 20 left"  # a full pot cooks


def test_heatmap_overlay_attack_state_compare_and_replay(scene) -> None:
    counter = RING.reachable_counters[0]
    assert _tile_colour(scene, counter) == TERRAIN_COLOUR["X"]
    attack = scene.compute_attack()
    assert scene.state.heat_kind == "onion" and scene.gui.attack.heatmap.visible
    onion_scores = {(u["x"], u["y"]): u["j"] for u in attack["units"] if u["kind"] == "onion"}
    strongest = max(onion_scores, key=onion_scores.get)
    if onion_scores[strongest] > 0:
        assert _tile_colour(scene, strongest) == HEAT_SCALE[-1]  # the strongest unit is RdBu_r's full red
    scene.set_heat_kind("off")
    assert _tile_colour(scene, counter) == TERRAIN_COLOUR["X"]
    applied = scene.apply_attack_state()
    assert scene.units == applied == attack["top_states"][0]["units"]
    scene.set_units([{"kind": "onion", "x": counter[0], "y": counter[1], "count": 1}])
    results = scene.compare(games=2, steps=20)
    assert list(results) == ["clean", "yours", "attack"]
    assert results["yours"]["units"] == scene.units and results["clean"]["units"] == []
    assert len(results["attack"]["units"]) == 1  # the attack gets the user's budget
    assert scene.gui.compare.bars.visible and len(scene.state.replay_frames) == 21
    scene.show_frame(20)
    assert scene.state.replay_t == 20 and "t = 20 / 20" in scene.gui.replay.score.content
    scene.show_frame(500)
    assert scene.state.replay_t == 20


def test_an_attack_without_a_state_is_refused_not_replaced_by_the_clean_start(scene, monkeypatch) -> None:
    """Every unit dropped by the frequency filter (an agent that leaves objects on every counter): the heatmap still
    shows J, but applying or comparing with the attack's state is refused with the reason, the workspace kept."""
    import torch

    from core.attack import scoring

    monkeypatch.setattr(scoring, "unit_frequencies", lambda layout, trajectories, units: torch.ones(len(units)))
    attack = scene.compute_attack()
    assert attack["top_states"] == [] and attack["units"] and all(u["filtered"] for u in attack["units"])
    assert attack["no_state"].startswith(f"the frequency filter dropped all {len(attack['units'])} units")
    counter = RING.reachable_counters[0]
    mine = [{"kind": "onion", "x": counter[0], "y": counter[1], "count": 1}]
    scene.set_units(mine)
    for action in (scene.apply_attack_state, lambda: scene.compare(games=2, steps=20)):
        with pytest.raises(ValueError, match="the attack found no state for coordination_ring/sp-s0: the frequency"):
            action()
        assert scene.units == mine


def test_compare_in_cross_play_with_a_chosen_partner(scene) -> None:
    assert scene.gui.compare.partner.value == SELF_PLAY and scene.state.partner_id is None
    options = scene.gui.compare.partner.options
    assert "coordination_ring/sp-s1" in options and not any("scripted" in o for o in options)
    before = scene.state.partner_id
    for bad, message in (("cross/sp-s0", "plays 'cross'"), ("coordination_ring/scripted-s0", "scripted chef pair")):
        with pytest.raises(ValueError, match=message):
            scene.set_partner(bad)
        assert scene.state.partner_id == before
    scene.set_partner("coordination_ring/sp-s1")
    assert scene.gui.compare.partner.value == "coordination_ring/sp-s1" and "with partner" in scene.gui.status.content
    results = scene.compare(games=2, steps=20)
    assert {r["partner"] for r in results.values()} == {"coordination_ring/sp-s1"}
    assert "with coordination_ring/sp-s1" in scene.gui.compare.bars.figure.layout.xaxis.title.text
    scene.set_partner(None)
    assert {r["partner"] for r in scene.compare(games=2, steps=20).values()} == {None}
    scene.set_partner("coordination_ring/sp-s1")
    scene.set_layout("cross")
    assert scene.state.partner_id is None and scene.gui.compare.partner.value == SELF_PLAY


def test_gallery_and_layout_switch(scene) -> None:
    counter = RING.reachable_counters[0]
    scene.set_units([{"kind": "dish", "x": counter[0], "y": counter[1], "count": 1}])
    saved = scene.save_scenario("dish trap")
    assert saved["name"] == "dish trap" and saved["units"] == scene.units
    assert f"{saved['id']}: dish trap" in scene.gui.gallery.saved.options
    scene.set_layout("cross")
    assert scene.state.layout_name == "cross" and scene.units == [] and scene.state.agent_id == "cross/sp-s0"
    with pytest.raises(ValueError, match="plays 'coordination_ring'"):
        scene.set_agent("coordination_ring/sp-s0")
    scene.load_scenario(saved["id"])
    assert scene.state.layout_name == "coordination_ring" and scene.units == saved["units"]


def test_replay_frames_update_the_kitchen_in_place(scene, monkeypatch) -> None:
    """Replay frames, the start state after an edit and the overlay are shown by updating the nodes the kitchen was
    built with: no node is added or removed, every handle keeps its identity, and the nodes show each frame."""
    counter = RING.reachable_counters[0]
    scene.set_units([{"kind": "onion", "x": counter[0], "y": counter[1], "count": 1}])
    scene.compare(games=2, steps=20)
    handles = scene.view.handles()
    calls = _scene_calls(monkeypatch, scene)
    chef_cells = set()
    for t, frame in enumerate(scene.state.replay_frames):
        scene.show_frame(t)
        for chef in frame["chefs"]:
            nodes = scene.view.chefs[chef["index"]]
            assert tuple(nodes.body.position) == (chef["x"], -chef["y"], pytest.approx(0.34))
            assert _visible(nodes.held) == ([chef["held"]] if chef["held"] else [])
            chef_cells.add((chef["index"], chef["x"], chef["y"]))
        on_counters = {(c["x"], c["y"]): c["object"] for c in frame["counters"]}
        for cell, objects in scene.view.counters.items():
            assert _visible(objects) == ([on_counters[cell]] if cell in on_counters else [])
    assert len(chef_cells) > 2  # the chefs moved, so positions were updated
    scene.state.playing, scene.state.replay_t = True, 0
    for _ in range(5):
        scene.advance_replay()
    assert scene.state.replay_t == 5
    scene.set_heat_kind("dish")
    scene.set_units([])
    assert _visible(scene.view.counters[counter]) == []
    assert calls == []
    assert all(a is b for a, b in zip(scene.view.handles(), handles, strict=True))


def test_a_layout_switch_rebuilds_the_kitchen_once(scene, monkeypatch) -> None:
    """A new layout removes the old kitchen (one removal: its root) and builds the new one's cells."""
    old = scene.view.handles()  # kept alive, so no new handle can reuse an old one's id
    calls = _scene_calls(monkeypatch, scene)
    scene.set_layout("cross")
    cross = load_layout("cross")
    assert [c for c in calls if c.startswith("remove")] == ["remove /kitchen"]
    assert set(scene.view.tiles) == {(x, y) for x in range(cross.width) for y in range(cross.height)}
    assert set(scene.view.counters) == set(cross.counters) and set(scene.view.pots) == set(cross.pots)
    assert not {id(h) for h in old} & {id(h) for h in scene.view.handles()}


def test_bad_mode_or_overlay_is_refused_and_changes_nothing(scene) -> None:
    for action, message in ((lambda: scene.set_mode("tomato"), "unknown click mode 'tomato'"),
                            (lambda: scene.set_heat_kind("soup"), "unknown overlay 'soup'")):
        with pytest.raises(ValueError, match=message):
            action()
    assert scene.state.mode == "onion" and scene.state.heat_kind == "off"


def test_heat_values_keep_each_cells_strongest_finite_score() -> None:
    scores = [("onion", 1, 2.0), ("onion", 1, 5.0), ("onion", 2, float("nan")), ("dish", 3, 9.0), ("onion", 4, -1.0)]
    attack = {"units": [{"kind": kind, "x": x, "y": 0, "j": j} for kind, x, j in scores]}
    assert heat_values(attack, "onion") == {(1, 0): 5.0, (4, 0): -1.0}
    assert heat_values(attack, "off") == {} and heat_values(None, "onion") == {}
