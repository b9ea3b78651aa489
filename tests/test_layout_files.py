"""overcooked_ai ``.layout`` files in and out, and the registry of user kitchens: checked against the reference
package (overcooked==0.2.1) and its 49 layout files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from core.errors import Refused
from core.paths import user_layouts_root
from core.sim.constants import Action, Obj
from core.sim.dynamics import step
from core.sim.interop import state_to_dicts, with_start_state
from core.sim.layout_files import MAX_LAYOUT_FILE_BYTES, layout_to_file, parse_layout_file, read_layout_file
from core.sim.layouts import (
    LAYOUT_NAMES,
    describe_layout,
    import_layout_file,
    layout_names,
    load_layout,
    save_user_layout,
)
from core.sim.perturb import enumerate_unit_perturbations
from core.sim.state import initial_state
from tests.reference import normalise_state_dict

overcooked_mdp = pytest.importorskip("overcooked.mdp.overcooked_mdp")
REFERENCE_DIR = Path(overcooked_mdp.__file__).parent.parent / "data" / "layouts"
REFERENCE_FILES = sorted(REFERENCE_DIR.glob("*.layout"))

TOMATO = "tomato dispenser 'T'"
ORDERS = "batlab's only order is the 3-onion soup"
ONE_CHEF = "missing chef start '2'"
REFUSED = {  # every reference file batlab cannot play, and the reason its message names
    **{name: TOMATO for name in (
        "asymmetric_advantages_tomato", "bonus_order_test", "counter_circuit", "cramped_corridor",
        "cramped_room_tomato", "forced_coordination_tomato", "inverse_marshmallow_experiment", "marshmallow_experiment",
        "marshmallow_experiment_coordination", "mdp_test", "simple_o_t", "simple_tomato", "soup_coordination",
        "tutorial_1", "tutorial_2", "tutorial_3", "you_shall_not_pass")},
    **{name: "start_all_orders = [" for name in ("cramped_room_o_3orders", "long_cook_time", "pipeline")},
    **{name: ONE_CHEF for name in ("cramped_room_single", "old_dynamics_cook_test", "old_dynamics_put_test")},
    "multiplayer_schelling": "chef start '3'",
    "simple_o": "recipe_times = [5]: the 3-onion soup's cooking time would be 5",
    "tutorial_0": "onion_value = 21 (x 3 onions): the 3-onion soup's value would be 63",
}
# old_dynamics_put_test.layout with a second chef, and an onion on a counter: a start state batlab can play
PUT_TEST = '''{
    "grid":  """XXPXX
                O 1 X
                X  2X
                XDXSX""",
    "start_bonus_orders": [],
    "start_all_orders" : [{ "ingredients" : ["onion", "onion","onion"]}],
    "start_state" : {
        "players": [{"position": [2, 1], "orientation": [0, -1], "held_object": {"name":"onion","position":[2,1]},},
                    {"position": [3, 2], "orientation": [1, 0], "held_object": None}],
        "objects": [{"name": "soup", "position": [2, 0],
                     "_ingredients": [{"name": "onion", "position": [2, 0]},{"name": "onion", "position": [2, 0]}],
                     "_cooking_tick": -1, "is_cooking": False, "is_ready": False, "is_idle": True, "cook_time": -1},
                    {"name": "onion", "position": [4, 1]}],
        "bonus_orders": [],
        "all_orders": [{"ingredients": ["onion", "onion","onion"]}]
    },
    "rew_shaping_params": None,
    "order_bonus": float('inf'),
    "layout_name": "put_test"
}'''


def _reference_start(path: Path) -> dict:
    """overcooked_ai's own loader on a file: its standard start state, and its grid."""
    overcooked_mdp.Recipe.configure({})  # its loader builds a start state's orders before configuring recipes
    mdp = overcooked_mdp.OvercookedGridworld.from_layout_name(str(path.with_suffix("")), old_dynamics=True)
    return {"state": normalise_state_dict(mdp.get_standard_start_state().to_dict()),
            "terrain": ["".join(row) for row in mdp.terrain_mtx], "starts": list(mdp.start_player_positions)}


def _ours(layout) -> dict:
    return {"state": normalise_state_dict(state_to_dicts(layout, initial_state(layout))[0]),
            "terrain": list(layout.terrain), "starts": list(layout.start_positions)}


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_builtin_round_trip_and_overcooked_ai_reads_it(name: str, tmp_path: Path) -> None:
    layout = load_layout(name)
    text = layout_to_file(layout)
    assert parse_layout_file(text, name=name) == layout
    path = tmp_path / f"{name}.layout"
    path.write_text(text)
    assert _reference_start(path) == _ours(layout)


def test_reference_files_import_or_are_refused_for_a_named_reason(tmp_path: Path) -> None:
    assert len(REFERENCE_FILES) == 49
    refused, imported = {}, []
    for path in REFERENCE_FILES:
        try:
            layout = parse_layout_file(path.read_text(), name=path.stem)
        except Refused as error:
            refused[path.stem] = str(error)
            continue
        imported.append(path.stem)
        text = layout_to_file(layout)
        assert parse_layout_file(text, name=path.stem) == layout, path.stem
        assert _reference_start(path) == _ours(layout), path.stem
        (tmp_path / path.name).write_text(text)
        assert _reference_start(tmp_path / path.name) == _ours(layout), path.stem
    assert set(refused) == set(REFUSED)
    for name, message in refused.items():
        assert REFUSED[name] in message and f"layout {name!r}" in message, (name, message)
    assert len(imported) == 23 and "cramped_room" in imported and "large_room" in imported


def test_start_state_becomes_the_games_start_and_matches_overcooked_ai(tmp_path: Path) -> None:
    parsed = read_layout_file(PUT_TEST, name="put_test")
    layout = parsed.layout
    assert parsed.ignored_keys == ("order_bonus", "layout_name")
    assert layout.start_state is not None and hash(layout) == hash(parse_layout_file(PUT_TEST, name="put_test"))
    path = tmp_path / "put_test.layout"
    path.write_text(PUT_TEST)
    assert _reference_start(path) == _ours(layout)
    path.write_text(layout_to_file(layout))
    assert _reference_start(path) == _ours(layout)
    assert parse_layout_file(layout_to_file(layout), name="put_test") == layout

    state = initial_state(layout, 3)
    assert state.held[:, 0].tolist() == [Obj.ONION] * 3
    assert state.objects[:, layout.cell_index((4, 1))].tolist() == [Obj.ONION] * 3
    # chef 1 faces the pot holding two onions: its third starts the cook at once (old dynamics)
    after, _, _ = step(layout, state, torch.tensor([[Action.INTERACT, Action.STAY]] * 3))
    pot = layout.cell_index((2, 0))
    assert after.pot_onions[:, pot].tolist() == [3] * 3 and after.held[:, 0].tolist() == [Obj.EMPTY] * 3
    # the filled pot and the onion's counter are not empty: no unit perturbation there
    cells = {unit.cell for unit in enumerate_unit_perturbations(layout)}
    assert (2, 0) not in cells and (4, 1) not in cells
    assert cells == set(layout.reachable_counters) - {(4, 1)}


def test_standard_start_state_is_dropped_and_builtins_are_unchanged() -> None:
    ring = load_layout("coordination_ring")
    assert ring.start_state is None
    standard = state_to_dicts(ring, initial_state(ring))[0]
    assert with_start_state(ring, standard) == ring
    moved = {**standard, "players": [standard["players"][1], standard["players"][0]]}
    with pytest.raises(Refused, match=r"player 0 stands on \(1, 2\), but the grid's chef '1' starts on \(2, 1\)"):
        with_start_state(ring, moved)
    with pytest.raises(Refused, match="timestep must be 0"):
        with_start_state(ring, {**standard, "timestep": 5})


def test_imported_layout_works_like_a_builtin(user_home: Path) -> None:
    from core.agents.policy import RandomPolicy
    from core.agents.rollout import rollout

    layout = import_layout_file(REFERENCE_DIR / "large_room.layout", name="big_room", made_by="cli")
    assert layout_names() == (*LAYOUT_NAMES, "big_room") and load_layout("big_room") == layout
    assert describe_layout("big_room") == "imported from overcooked_ai .layout (cli)"
    sidecar = json.loads((user_layouts_root() / "big_room.json").read_text())
    assert sidecar["format"] == "overcooked_ai .layout" and sidecar["made_by"] == "cli"
    assert sidecar["file"] == "large_room.layout" and len(sidecar["sha256"]) == 64 and sidecar["ignored_keys"] == []
    end = rollout(layout, RandomPolicy(seed=1), initial_state(layout, 4), steps=50)
    assert end.timestep.tolist() == [50] * 4 and not end.pos.equal(initial_state(layout, 4).pos)
    assert len(enumerate_unit_perturbations(layout)) == 2 * len(layout.reachable_counters) + 3 * len(layout.pots)

    drawn = parse_layout_file(layout_to_file(load_layout("cramped_room")), name="my_room")
    save_user_layout(drawn, source={"format": "drawn", "made_by": "dashboard"})
    assert layout_names()[-2:] == ("big_room", "my_room") and describe_layout("my_room") == "drawn in the dashboard"


def test_cache_follows_batlab_home(monkeypatch, tmp_path: Path) -> None:
    import_layout_file(REFERENCE_DIR / "large_room.layout", name="room", made_by="cli")
    first = load_layout("room")
    monkeypatch.setenv("BATLAB_HOME", str(tmp_path / "other"))
    with pytest.raises(Refused, match="unknown layout 'room'"):
        load_layout("room")
    import_layout_file(REFERENCE_DIR / "bottleneck.layout", name="room", made_by="cli")
    assert load_layout("room").rows != first.rows and load_layout("room").rows[0] == "XXOXDXX"


HOSTILE = {
    "a call": ("{'grid': __import__('os').system('touch /tmp/pwned')}", r"a call \(__import__\('os'\).system\(...\)\)"),
    "a lambda": ("{'grid': (lambda: 'XXX')()}", "a call"),
    "a bare lambda": ("{'grid': 'X', 'f': lambda: 1}", "Lambda"),
    "attribute access": ("{'grid': ''.join}", "Attribute"),
    "a name": ("{'grid': grid}", "Name"),
    "arithmetic": ("{'grid': 'XX' * 3}", "BinOp"),
    "not a dict": ("['XXX']", "a .layout file is a dict"),
    "a syntax error": ("{'grid': ", "not a .layout file"),
    "missing grid": ("{'start_all_orders': []}", "no 'grid'"),
    "ragged grid": ('{"grid": """XXPXX\n    O  2O\n    X1 X\n    XDXSX""", "start_all_orders": []}', "ragged grid"),
    "an unknown key": (PUT_TEST.replace('"layout_name": "put_test"', '"horizon": 3'), "unknown key 'horizon' = 3"),
    "an unpaired value": (PUT_TEST.replace('"layout_name": "put_test"', '"tomato_value": 3'),
                          "tomato_value without onion_value"),
    "new dynamics": (PUT_TEST.replace('"layout_name": "put_test"', '"old_dynamics": False'), "old_dynamics = False"),
    "bonus orders": (PUT_TEST.replace('"start_bonus_orders": []', '"start_bonus_orders": [{"ingredients": ["onion"]}]'),
                     "start_bonus_orders = .* batlab has no bonus orders"),
    "a long cook": (PUT_TEST.replace('"layout_name": "put_test"', '"cook_time": 25'), "cook_time = 25: .* would be 25"),
    "a third chef": (PUT_TEST.replace("O 1 X", "O 13X"), "chef start '3'"),
    "an onion on the floor": (PUT_TEST.replace('"position": [4, 1]', '"position": [1, 2]'), "neither"),
}


@pytest.mark.parametrize("case", HOSTILE, ids=list(HOSTILE))
def test_hostile_or_broken_files_are_refused_and_nothing_is_written(case: str, tmp_path: Path) -> None:
    text, reason = HOSTILE[case]
    with pytest.raises(Refused, match=reason):
        import_layout_file(text, name="hostile", made_by="dashboard")
    assert not Path("/tmp/pwned").exists() or case != "a call"
    assert not user_layouts_root().exists() or list(user_layouts_root().iterdir()) == []


def test_bad_names_sizes_and_clashes_are_refused(tmp_path: Path) -> None:
    good = (REFERENCE_DIR / "cramped_room.layout").read_text()
    for name, reason in (("Bad-Name", r"\[a-z0-9_\]\+"), ("../up", r"\[a-z0-9_\]\+"), ("cramped_room", "built-in")):
        with pytest.raises(Refused, match=reason):
            import_layout_file(good, name=name, made_by="cli")
    huge = good + " " * MAX_LAYOUT_FILE_BYTES
    with pytest.raises(Refused, match="over the 65536 byte limit"):
        import_layout_file(huge, name="huge", made_by="cli")
    big_file = tmp_path / "huge.layout"
    big_file.write_text(huge)
    with pytest.raises(Refused, match="over the 65536 byte limit"):
        import_layout_file(big_file, made_by="cli")
    with pytest.raises(Refused, match="unknown layout '../up'"):
        load_layout("../up")
    assert not user_layouts_root().exists() or list(user_layouts_root().iterdir()) == []
    import_layout_file(good, name="mine", made_by="cli")
    before = sorted(p.name for p in user_layouts_root().iterdir())
    with pytest.raises(Refused, match="exists already"):
        import_layout_file((REFERENCE_DIR / "large_room.layout").read_text(), name="mine", made_by="cli")
    assert sorted(p.name for p in user_layouts_root().iterdir()) == before == ["mine.json", "mine.layout"]
    assert load_layout("mine").rows == load_layout("cramped_room").rows


def test_cli_import_list_export(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from app.cli import app

    runner = CliRunner()
    result = runner.invoke(app, ["layouts", "import", str(REFERENCE_DIR / "large_room.layout"), "--name", "big"])
    assert result.exit_code == 0, result.output
    assert "imported big: 7x7" in result.output
    rows = json.loads(runner.invoke(app, ["layouts", "list", "--json"]).output)
    assert rows[-1]["name"] == "big" and rows[-1]["provenance"] == "imported from overcooked_ai .layout (cli)"
    exported = runner.invoke(app, ["layouts", "export", "big"]).output
    assert parse_layout_file(exported, name="big") == load_layout("big")
    out = tmp_path / "ring.layout"
    assert runner.invoke(app, ["layouts", "export", "coordination_ring", "--out", str(out)]).exit_code == 0
    assert parse_layout_file(out.read_text(), name="coordination_ring") == load_layout("coordination_ring")
    refused = runner.invoke(app, ["layouts", "import", str(REFERENCE_DIR / "tutorial_0.layout")])
    assert refused.exit_code == 2 and "onion_value = 21" in refused.output
    assert sorted(p.name for p in user_layouts_root().iterdir()) == ["big.json", "big.layout"]
