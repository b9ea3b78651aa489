"""Differential tests: batlab's batched simulator against the reference overcooked_ai (overcooked==0.2.1).

Every step compares each game's full state dict, both chefs' sparse and shaped rewards and both chefs' lossless
encodings, from standard, randomly perturbed and random mid-game start states, on all ten layouts. Half the games
play random joint actions; the other half follow the scripted pair with random actions mixed in, so that soups are
cooked, picked up and delivered on every layout.
"""

from __future__ import annotations

import random
import zlib

import numpy as np
import pytest
import torch

from core.agents.scripted import ScriptedPair
from core.sim.dynamics import step
from core.sim.encoding import encode
from core.sim.interop import state_from_dicts, state_to_dicts
from core.sim.layouts import LAYOUT_NAMES, load_layout
from core.sim.perturb import apply_perturbations, enumerate_unit_perturbations
from core.sim.state import initial_state
from tests.reference import (
    normalise_state_dict,
    random_state_dict,
    reference_action,
    reference_encoding,
    reference_mdp,
)

pytest.importorskip("overcooked")
from overcooked.mdp.overcooked_mdp import OvercookedState  # noqa: E402

HORIZON = 400
GAMES = 16  # 4 standard, 6 perturbed, 6 random mid-game starts
STEPS = 640  # 16 x 640 = 10,240 compared steps per layout
ACTION_WEIGHTS = [1, 1, 1, 1, 1, 2]  # interact twice as often, to exercise more interactions
SCRIPTED_GAMES = slice(8, 16)  # these games follow the scripted pair (with random actions) so soups get delivered
SCRIPTED_EPSILON = 0.2


def random_perturbed_dict(layout, rng: random.Random) -> dict:
    units = enumerate_unit_perturbations(layout)
    chosen, cells = [], set()
    for unit in rng.sample(units, len(units)):
        if unit.cell not in cells:
            chosen.append(unit)
            cells.add(unit.cell)
        if len(chosen) == rng.randint(1, 3):
            break
    return state_to_dicts(layout, apply_perturbations(layout, initial_state(layout), chosen))[0]


def start_dicts(layout, rng: random.Random) -> list[dict]:
    standard = state_to_dicts(layout, initial_state(layout))[0]
    return (
        [standard] * 4
        + [random_perturbed_dict(layout, rng) for _ in range(6)]
        + [random_state_dict(layout, rng, horizon=HORIZON) for _ in range(6)]
    )


def assert_same(layout, mdp, ours, reference_states, where: str) -> None:
    our_dicts = state_to_dicts(layout, ours)
    for game, (mine, theirs) in enumerate(zip(our_dicts, reference_states)):
        expected = normalise_state_dict(theirs.to_dict())
        assert normalise_state_dict(mine) == expected, f"{layout.name}: state differs at {where}, game {game}"
    expected_obs = np.stack([reference_encoding(mdp, s, HORIZON) for s in reference_states])
    our_obs = encode(layout, ours, horizon=HORIZON).numpy().astype(np.int64)
    if not np.array_equal(our_obs, expected_obs):
        game, chef, channel, y, x = np.argwhere(our_obs != expected_obs)[0]
        raise AssertionError(
            f"{layout.name}: encoding differs at {where}, game {game}, chef {chef}, channel {channel}, "
            f"cell ({x}, {y}): ours {our_obs[game, chef, channel, y, x]}, reference "
            f"{expected_obs[game, chef, channel, y, x]}"
        )


@pytest.mark.parametrize("name", LAYOUT_NAMES)
@pytest.mark.slow
def test_random_play_matches_reference(name: str) -> None:
    layout = load_layout(name)
    mdp = reference_mdp(layout)
    rng = random.Random(zlib.crc32(name.encode()))
    dicts = start_dicts(layout, rng)
    reference_states = [OvercookedState.from_dict(d) for d in dicts]
    ours = state_from_dicts(layout, dicts)
    assert_same(layout, mdp, ours, reference_states, "the start")
    scripted = ScriptedPair(layout, epsilon=SCRIPTED_EPSILON, seed=0)
    delivered = shaped_events = 0
    for t in range(STEPS):
        actions = [rng.choices(range(6), weights=ACTION_WEIGHTS, k=2) for _ in range(GAMES)]
        actions[SCRIPTED_GAMES] = scripted.act(ours.index(SCRIPTED_GAMES)).tolist()
        ours, sparse, shaped = step(layout, ours, torch.tensor(actions))
        for game in range(GAMES):
            joint = [reference_action(a) for a in actions[game]]
            reference_states[game], info = mdp.get_state_transition(reference_states[game], joint)
            assert sparse[game].tolist() == list(info["sparse_reward_by_agent"]), f"{name}: sparse, step {t}"
            assert shaped[game].tolist() == list(info["shaped_reward_by_agent"]), f"{name}: shaped, step {t}"
        delivered += int(sparse.sum()) // 20
        shaped_events += int((shaped > 0).sum())
        assert_same(layout, mdp, ours, reference_states, f"step {t}")
    # The comparison is only meaningful if the interesting rules fired.
    assert shaped_events > 0, f"{name}: no shaped reward in {GAMES * STEPS} steps"
    assert delivered > 0, f"{name}: no soup delivered in {GAMES * STEPS} steps"
