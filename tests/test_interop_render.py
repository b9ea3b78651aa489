"""overcooked_ai state-dict interop (round trips and bad input) and the text / JSON renderings."""

from __future__ import annotations

import copy
import json
import random

import pytest
import torch

from core.sim.dynamics import step
from core.sim.interop import state_from_dicts, state_to_dicts
from core.sim.layouts import LAYOUT_NAMES, load_layout
from core.sim.perturb import UnitPerturbation, apply_perturbations
from core.sim.render import frame_json, render_text
from core.sim.state import initial_state
from tests.reference import normalise_state_dict, random_state_dict


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_round_trip_of_random_states(name: str) -> None:
    pytest.importorskip("overcooked")
    layout = load_layout(name)
    rng = random.Random(1)
    dicts = [random_state_dict(layout, rng) for _ in range(20)]
    state = state_from_dicts(layout, dicts)
    back = state_to_dicts(layout, state)
    assert [normalise_state_dict(d) for d in back] == [normalise_state_dict(d) for d in dicts_with_reference_fields(dicts)]
    assert state_from_dicts(layout, back).equal(state)


def dicts_with_reference_fields(dicts):
    """Our dicts carry overcooked_ai's derived soup fields (is_cooking, ...); add them to the generated ones."""
    from overcooked.mdp.overcooked_mdp import OvercookedState

    from tests.reference import reference_mdp

    reference_mdp(load_layout("cramped_room"))  # configures overcooked_ai's global Recipe class
    return [OvercookedState.from_dict(d).to_dict() for d in dicts]


def test_standard_start_equals_reference() -> None:
    from tests.reference import reference_mdp

    for name in LAYOUT_NAMES:
        layout = load_layout(name)
        expected = reference_mdp(layout).get_standard_start_state().to_dict()
        assert normalise_state_dict(state_to_dicts(layout, initial_state(layout))[0]) == normalise_state_dict(expected)


def _ring_dict():
    ring = load_layout("coordination_ring")
    return ring, state_to_dicts(ring, initial_state(ring))[0]


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["players"].pop(), "exactly 2 players"),
        (lambda d: d["players"][0].update(position=(0, 0)), r"\(0, 0\) is not a floor cell"),
        (lambda d: d["players"][0].update(position=(7, 1)), "off the 5x5 grid"),
        (lambda d: d["players"][0].update(orientation=(1, 1)), "orientation must be one of"),
        (lambda d: d["players"][1].update(position=(2, 1)), "both players stand on"),
        (lambda d: d["players"][0].update(held_object={"name": "tomato", "position": (2, 1)}), "unsupported object"),
        (lambda d: d["objects"].append({"name": "onion", "position": (1, 1)}), "neither"),
        (lambda d: d["objects"].append({"name": "onion", "position": (3, 0)}), "only a soup can be in the pot"),
        (
            lambda d: d["objects"].append(
                {"name": "soup", "position": (2, 2), "_ingredients": [{"name": "onion", "position": (2, 2)}],
                 "cooking_tick": -1}
            ),
            "finished 3-onion soup",
        ),
        (
            lambda d: d["objects"].append(
                {"name": "soup", "position": (3, 0), "_ingredients": [{"name": "onion", "position": (3, 0)}] * 2,
                 "cooking_tick": 4}
            ),
            "only 3-onion soups cook",
        ),
        (lambda d: d.update(timestep=-3), "timestep must be a non-negative integer"),
    ],
)
def test_bad_dicts_raise_value_error(edit, message) -> None:
    ring, d = _ring_dict()
    bad = copy.deepcopy(d)
    edit(bad)
    with pytest.raises(ValueError, match=message):
        state_from_dicts(ring, [d, bad])


def test_single_dict_instead_of_list_is_refused() -> None:
    ring, d = _ring_dict()
    with pytest.raises(ValueError, match="list of state dicts"):
        state_from_dicts(ring, d)


def test_render_text_shows_chefs_objects_and_pots() -> None:
    ring = load_layout("coordination_ring")
    state = apply_perturbations(
        ring, initial_state(ring), [UnitPerturbation("onion", 2, 2), UnitPerturbation("pot_onions", 3, 0, 3)]
    )
    text = render_text(ring, state)
    rows = text.splitlines()
    assert rows[0].split()[3] == "P~20"  # pot at (3, 0) cooking with 20 steps left
    assert rows[1].split()[2] == "1^"  # chef 1 at (2, 1) facing north
    assert rows[2].split()[2] == "Xo"  # onion on the island counter (2, 2)
    assert rows[-1].startswith("t=0")
    # chef 1 moves east: the arrow follows
    state, _, _ = step(ring, state, torch.tensor([[2, 4]]))
    assert render_text(ring, state).splitlines()[1].split()[3] == "1>"


def test_frame_json_is_serialisable_and_complete() -> None:
    ring = load_layout("coordination_ring")
    state = apply_perturbations(ring, initial_state(ring), [UnitPerturbation("dish", 0, 1)])
    frame = json.loads(json.dumps(frame_json(ring, state)))
    assert frame["width"] == 5 and frame["terrain"] == list(ring.terrain)
    assert frame["chefs"][0] == {"index": 0, "x": 2, "y": 1, "orientation": "north", "held": None}
    assert frame["counters"] == [{"x": 0, "y": 1, "object": "dish"}]
    assert [p["onions"] for p in frame["pots"]] == [0, 0]


def test_step_rejects_out_of_range_actions() -> None:
    ring = load_layout("coordination_ring")
    state = initial_state(ring, 2)
    for bad in (torch.tensor([[0, 6], [1, 1]]), torch.tensor([[-1, 0], [1, 1]])):
        with pytest.raises(ValueError, match="actions must be integers in 0..5"):
            step(ring, state, bad)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 2\)"):
        step(ring, state, torch.zeros(3, 2, dtype=torch.long))


def test_numpy_integer_positions_are_accepted_and_none_timestep_refused() -> None:
    import numpy as np

    ring, d = _ring_dict()
    d = copy.deepcopy(d)
    d["players"][0]["position"] = (np.int64(2), np.int64(1))
    assert state_from_dicts(ring, [d]).equal(initial_state(ring))
    d["timestep"] = None
    with pytest.raises(ValueError, match="timestep must be a non-negative integer"):
        state_from_dicts(ring, [d])
