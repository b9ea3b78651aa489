"""The rule tables of core/sim/cells.py: codes round-trip, and the step that looks them up still plays overcooked_ai's
game where the tables are easiest to get wrong: both chefs interacting with the same cell in one step, and every
interaction from every kind of hand and cell."""

from __future__ import annotations

import random

import pytest
import torch

from core.sim.cells import NUM_CELL_CODES, cell_code, cell_contents, rule_tables
from core.sim.constants import COOK_TIME, IDLE_TICK, Obj
from core.sim.dynamics import step
from core.sim.encoding import encode
from core.sim.interop import state_from_dicts, state_to_dicts
from core.sim.layouts import load_layout
from tests.reference import normalise_state_dict, random_state_dict, reference_action, reference_encoding, reference_mdp


def test_cell_codes_round_trip_and_cover_every_cell() -> None:
    seen = set()
    for obj in Obj:
        for onions in range(4):
            for tick in range(IDLE_TICK, COOK_TIME + 1):
                code = cell_code(obj, onions, tick)
                assert cell_contents(code) == (obj, onions, tick)
                seen.add(code)
    assert seen == set(range(NUM_CELL_CODES))
    contents = rule_tables(torch.device("cpu")).contents
    assert [tuple(row) for row in contents.tolist()] == [cell_contents(c) for c in range(NUM_CELL_CODES)]


def _facing_same_cell(layout, rng: random.Random, wanted: int) -> list[dict]:
    """Random mid-game states in which both chefs face the same cell (a counter or a pot between them)."""
    found = []
    for _ in range(50_000):
        d = random_state_dict(layout, rng)
        faced = {tuple(p + o for p, o in zip(chef["position"], chef["orientation"])) for chef in d["players"]}
        if len(faced) == 1:
            found.append(d)
            if len(found) == wanted:
                break
    return found


@pytest.mark.parametrize("name", ["forced_coordination", "cross"])
def test_both_chefs_on_one_cell_and_every_joint_action_match_overcooked_ai(name: str) -> None:
    """Chef 1 sees the cell as chef 0 left it (chef 0 drops, chef 1 picks the object up in the same step, ...):
    all 36 joint actions from states where both chefs face one cell, against the reference."""
    pytest.importorskip("overcooked")
    from overcooked.mdp.overcooked_mdp import OvercookedState

    layout = load_layout(name)
    mdp = reference_mdp(layout)
    dicts = _facing_same_cell(layout, random.Random(5), wanted=6)
    assert len(dicts) == 6, f"{name}: too few states with both chefs facing one cell"
    joint = [(a, b) for a in range(6) for b in range(6)]
    starts = [d for d in dicts for _ in joint]
    ours, sparse, shaped = step(layout, state_from_dicts(layout, starts), torch.tensor(joint * len(dicts)))
    our_dicts = state_to_dicts(layout, ours)
    our_obs = encode(layout, ours, horizon=400).numpy()
    changed = 0
    for game, (start, actions) in enumerate(zip(starts, joint * len(dicts))):
        reference, info = mdp.get_state_transition(OvercookedState.from_dict(start),
                                                   [reference_action(a) for a in actions])
        assert normalise_state_dict(our_dicts[game]) == normalise_state_dict(reference.to_dict()), (game, actions)
        assert sparse[game].tolist() == list(info["sparse_reward_by_agent"])
        assert shaped[game].tolist() == list(info["shaped_reward_by_agent"])
        assert (our_obs[game] == reference_encoding(mdp, reference, 400)).all()
        changed += normalise_state_dict(start)["objects"] != normalise_state_dict(reference.to_dict())["objects"]
    assert changed > 0, "no interaction changed the shared cell: the test exercised nothing"
