"""The viser scene's behaviour driven from Python (what the GUI callbacks call): placing, refusing, the heatmap
overlay, applying the attack's state, the live comparison, replay and the gallery."""

from __future__ import annotations

import socket

import pytest

from app.scene import SELF_PLAY, TERRAIN_COLOUR, start_scene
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


def _tile_colour(scene, cell) -> tuple[int, int, int]:
    handle = next(h for h in scene._static if h.name == f"/kitchen/tile/{cell[0]}_{cell[1]}")
    return tuple(int(v) for v in handle.color)


def test_clicks_place_swap_remove_and_refuse(scene) -> None:
    assert scene.layout_name == "coordination_ring" and scene.agent_id == "coordination_ring/sp-s0"
    counter, pot = RING.reachable_counters[0], RING.reachable_pots[0]
    assert scene.click_cell(*counter) and scene.units == [{"kind": "onion", "x": counter[0], "y": counter[1],
                                                           "count": 1}]
    scene.mode = "dish"
    assert scene.click_cell(*counter) and [u["kind"] for u in scene.units] == ["dish"]  # swapped, not stacked
    scene.mode = "pot 3"
    assert scene.click_cell(*pot) and scene.units[-1] == {"kind": "pot_onions", "x": pot[0], "y": pot[1], "count": 3}
    assert not scene.click_cell(*counter) and "is not a pot" in scene.message
    scene.mode = "onion"
    before = scene.units
    assert not scene.click_cell(0, 0) and "not reachable" in scene.message and scene.units == before
    assert scene.click_cell(*RING.reachable_counters[1])
    assert not scene.click_cell(*RING.reachable_counters[2]) and "exceed the budget of 3" in scene.message
    assert len(scene.units) == 3 and "3 / 3" in scene.gui.status.content
    scene.mode = "remove"
    assert scene.click_cell(*counter) and len(scene.units) == 2
    assert not scene.click_cell(*counter) and "nothing placed" in scene.message
    names = {h.name for h in scene._dynamic}
    assert f"/kitchen/pot/{pot[0]}_{pot[1]}_onion2" in names  # the 3-onion pot is drawn with its onions


def test_heatmap_overlay_attack_state_compare_and_replay(scene) -> None:
    counter = RING.reachable_counters[0]
    assert _tile_colour(scene, counter) == TERRAIN_COLOUR["X"]
    attack = scene.compute_attack()
    assert scene.heat_kind == "onion" and scene.gui.heatmap.visible
    onion_scores = {(u["x"], u["y"]): u["j"] for u in attack["units"] if u["kind"] == "onion"}
    strongest = max(onion_scores, key=onion_scores.get)
    if onion_scores[strongest] > 0:
        assert _tile_colour(scene, strongest) == (255, 0, 0)  # the strongest unit is full red
    scene.heat_kind = "off"
    scene._colour_tiles()
    assert _tile_colour(scene, counter) == TERRAIN_COLOUR["X"]
    applied = scene.apply_attack_state()
    assert scene.units == applied == attack["top_states"][0]["units"]
    scene.set_units([{"kind": "onion", "x": counter[0], "y": counter[1], "count": 1}])
    results = scene.compare(games=2, steps=20)
    assert list(results) == ["clean", "yours", "attack"]
    assert results["yours"]["units"] == scene.units and results["clean"]["units"] == []
    assert len(results["attack"]["units"]) == 1  # the attack gets the user's budget
    assert scene.gui.bars.visible and len(scene.replay_frames) == 21
    scene.show_frame(20)
    assert scene.replay_t == 20 and "t = 20 / 20" in scene.gui.score.content
    scene.show_frame(500)
    assert scene.replay_t == 20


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
    assert scene.gui.partner.value == SELF_PLAY and scene.partner_id is None
    options = scene.gui.partner.options
    assert "coordination_ring/sp-s1" in options and not any("scripted" in o for o in options)
    before = scene.partner_id
    for bad, message in (("cross/sp-s0", "plays 'cross'"), ("coordination_ring/scripted-s0", "scripted chef pair")):
        with pytest.raises(ValueError, match=message):
            scene.set_partner(bad)
        assert scene.partner_id == before
    scene.set_partner("coordination_ring/sp-s1")
    assert scene.gui.partner.value == "coordination_ring/sp-s1" and "with partner" in scene.gui.status.content
    results = scene.compare(games=2, steps=20)
    assert {r["partner"] for r in results.values()} == {"coordination_ring/sp-s1"}
    assert "with coordination_ring/sp-s1" in scene.gui.bars.figure.layout.title.text
    scene.set_partner(None)
    assert {r["partner"] for r in scene.compare(games=2, steps=20).values()} == {None}
    scene.set_partner("coordination_ring/sp-s1")
    scene.set_layout("cross")
    assert scene.partner_id is None and scene.gui.partner.value == SELF_PLAY


def test_gallery_and_layout_switch(scene) -> None:
    counter = RING.reachable_counters[0]
    scene.set_units([{"kind": "dish", "x": counter[0], "y": counter[1], "count": 1}])
    saved = scene.save_scenario("dish trap")
    assert saved["name"] == "dish trap" and saved["units"] == scene.units
    scene.gui.refresh()
    assert f"{saved['id']}: dish trap" in scene.gui.saved.options
    scene.set_layout("cross")
    assert scene.layout_name == "cross" and scene.units == [] and scene.agent_id == "cross/sp-s0"
    with pytest.raises(ValueError, match="plays 'coordination_ring'"):
        scene.set_agent("coordination_ring/sp-s0")
    scene.load_scenario(saved["id"])
    assert scene.layout_name == "coordination_ring" and scene.units == saved["units"]
