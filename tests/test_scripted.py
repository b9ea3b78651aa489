"""Tests of the scripted chef pair: every layout is solvable, actions are valid, play is reproducible and robust."""

from __future__ import annotations

import random

import pytest
import torch

from core.agents.scripted import ScriptedPair, scripted_rollout
from core.sim.constants import COOK_TIME, DELIVERY_REWARD, IDLE_TICK, NUM_ACTIONS, ONIONS_PER_SOUP, Obj
from core.sim.dynamics import step
from core.sim.layout import Layout
from core.sim.layouts import LAYOUT_NAMES, load_layout
from core.sim.state import State, initial_state

torch.set_num_threads(2)

SOLVE_STEPS = 400  # every layout must see a soup delivered within this many steps
NOISY_EPSILON = 0.05
SHORT_STEPS = 60
SCORE_STEPS = 800
# Floors well below what the pair scores (mean over games, epsilon 0.05, 800 steps), to catch regressions only.
SCORE_FLOORS = {
    "coordination_ring": 500,
    "cross": 460,
    "double_rings": 380,
    "double_counters": 280,
    "matrix": 420,
    "clear_divider": 680,
    "forced_coordination": 400,
}


def _run(layout: Layout, pair: ScriptedPair, state: State, steps: int) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Play ``steps`` steps; returns the per-game team sparse score and the actions of every step."""
    score = torch.zeros(state.batch_size, dtype=torch.long)
    history = []
    for _ in range(steps):
        actions = pair.act(state)
        history.append(actions)
        state, sparse, _ = step(layout, state, actions)
        score += sparse.sum(1)
    return score, history


def _reachable_counters_of(layout: Layout, chef: int) -> list[int]:
    floor = layout.reachable_floor[chef]
    return [layout.cell_index(k) for k in layout.counters if any(n in floor for n in layout.neighbours(k))]


# ---------------------------------------------------------------------------------------------- solvability


@pytest.mark.parametrize("epsilon", [0.0, NOISY_EPSILON])
@pytest.mark.parametrize("name", LAYOUT_NAMES)
@pytest.mark.slow
def test_delivers_a_soup_within_400_steps(name: str, epsilon: float) -> None:
    result = scripted_rollout(name, steps=SOLVE_STEPS, batch=2, epsilon=epsilon, seed=7)
    assert all(score >= DELIVERY_REWARD for score in result["scores"]), result
    assert all(first is not None and first < SOLVE_STEPS for first in result["first_delivery"])


def test_forced_coordination_needs_and_gets_hand_overs() -> None:
    layout = load_layout("forced_coordination")
    chef0, chef1 = layout.reachable_floor
    assert not chef0 & chef1, "the chefs work in separate areas"
    # Chef 0 reaches no dispenser and chef 1 no pot: every soup needs objects passed over a counter.
    for cells, targets in ((chef0, layout.onion_dispensers + layout.dish_dispensers), (chef1, layout.pots)):
        assert not any(n in cells for t in targets for n in layout.neighbours(t))
    result = scripted_rollout(layout, steps=SOLVE_STEPS, epsilon=0.0)
    assert result["soups"][0] >= 5


def test_rollout_report_is_consistent() -> None:
    result = scripted_rollout("cramped_room", steps=SHORT_STEPS * 2, batch=3, epsilon=NOISY_EPSILON, seed=1)
    assert len(result["scores"]) == len(result["soups"]) == len(result["first_delivery"]) == 3
    assert result["total"] == sum(result["scores"])
    assert result["mean"] == pytest.approx(result["total"] / 3)
    assert [s // DELIVERY_REWARD for s in result["scores"]] == result["soups"]


@pytest.mark.parametrize("name", sorted(SCORE_FLOORS))
@pytest.mark.slow
def test_scores_stay_near_the_reference(name: str) -> None:
    result = scripted_rollout(name, steps=SCORE_STEPS, batch=4, epsilon=NOISY_EPSILON, seed=0)
    assert result["mean"] >= SCORE_FLOORS[name], result["scores"]


# ---------------------------------------------------------------------------------------------- actions


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_actions_are_valid_and_shaped(name: str) -> None:
    layout = load_layout(name)
    pair = ScriptedPair(layout, epsilon=0.5, seed=3)
    state = initial_state(layout, 3)
    for _ in range(SHORT_STEPS // 2):
        actions = pair.act(state)
        assert actions.shape == (3, 2)
        assert actions.dtype == torch.int64
        assert actions.device == state.device
        assert int(actions.min()) >= 0 and int(actions.max()) < NUM_ACTIONS
        state, _, _ = step(layout, state, actions)


def test_epsilon_is_validated() -> None:
    with pytest.raises(ValueError):
        ScriptedPair("cramped_room", epsilon=1.5)


def test_epsilon_one_is_uniformly_random() -> None:
    layout = load_layout("cramped_room")
    pair = ScriptedPair(layout, epsilon=1.0, seed=0)
    state = initial_state(layout, 50)
    counts = torch.bincount(pair.act(state).flatten(), minlength=NUM_ACTIONS)
    assert bool((counts > 0).all()), counts


# ---------------------------------------------------------------------------------------------- reproducibility


def test_same_seed_replays_exactly() -> None:
    layout = load_layout("coordination_ring")
    runs = [
        _run(layout, ScriptedPair(layout, epsilon=0.2, seed=5), initial_state(layout, 2), SHORT_STEPS * 2)
        for _ in range(2)
    ]
    assert torch.equal(runs[0][0], runs[1][0])
    assert all(torch.equal(a, b) for a, b in zip(runs[0][1], runs[1][1]))


def test_reset_replays_and_other_seeds_differ() -> None:
    layout = load_layout("coordination_ring")
    pair = ScriptedPair(layout, epsilon=0.2, seed=5)
    _, first = _run(layout, pair, initial_state(layout, 2), SHORT_STEPS)
    pair.reset()
    _, again = _run(layout, pair, initial_state(layout, 2), SHORT_STEPS)
    _, other = _run(layout, ScriptedPair(layout, epsilon=0.2, seed=6), initial_state(layout, 2), SHORT_STEPS)
    assert all(torch.equal(a, b) for a, b in zip(first, again))
    assert not all(torch.equal(a, b) for a, b in zip(first, other))


def test_new_episode_in_the_same_pair_plays_like_a_fresh_pair() -> None:
    # A game whose timestep goes back starts over: no route or task of the old game may leak into it. (Without
    # noise the generator only breaks standoffs, which the opening steps do not have.)
    layout = load_layout("cross")
    pair = ScriptedPair(layout, epsilon=0.0)
    _run(layout, pair, initial_state(layout), SHORT_STEPS)
    _, again = _run(layout, pair, initial_state(layout), SHORT_STEPS // 3)
    _, fresh = _run(layout, ScriptedPair(layout, epsilon=0.0), initial_state(layout), SHORT_STEPS // 3)
    assert all(torch.equal(a, b) for a, b in zip(again, fresh))


# ---------------------------------------------------------------------------------------------- batches


def _perturbed_state(layout: Layout, batch: int, seed: int) -> State:
    """Games that differ: chefs moved, objects on counters and in hands, pots filled, cooking or ready."""
    rng = random.Random(seed)
    state = initial_state(layout, batch)
    shared = layout.reachable_floor[0] == layout.reachable_floor[1]
    regions = [sorted(layout.cell_index(c) for c in r) for r in layout.reachable_floor]
    counters = sorted(set(_reachable_counters_of(layout, 0)) | set(_reachable_counters_of(layout, 1)))
    for b in range(batch):
        if shared:
            state.pos[b] = torch.tensor(rng.sample(regions[0], 2))
        else:
            state.pos[b] = torch.tensor([rng.choice(regions[0]), rng.choice(regions[1])])
        state.ori[b] = torch.tensor([rng.randrange(4), rng.randrange(4)])
        state.held[b] = torch.tensor([rng.choice(list(Obj)) for _ in range(2)], dtype=state.held.dtype)
        for k in counters:
            if rng.random() < 0.3:
                state.objects[b, k] = rng.choice([Obj.ONION, Obj.DISH, Obj.SOUP])
        for p in layout.pots:
            i = layout.cell_index(p)
            onions = rng.randrange(ONIONS_PER_SOUP + 1)
            state.pot_onions[b, i] = onions
            if onions == ONIONS_PER_SOUP:
                state.pot_tick[b, i] = rng.choice([IDLE_TICK, 0, COOK_TIME // 2, COOK_TIME])
    return state


@pytest.mark.parametrize("name", ["coordination_ring", "forced_coordination", "clear_divider"])
def test_games_in_a_batch_are_planned_independently(name: str) -> None:
    layout = load_layout(name)
    state = _perturbed_state(layout, 3, seed=11)
    assert not torch.equal(state.pos[0], state.pos[1]) or not torch.equal(state.objects[0], state.objects[1])
    # Game 0 plays the same alone as next to two other games (its random stream is its own too).
    _, together = _run(layout, ScriptedPair(layout, epsilon=0.1, seed=2), state, SHORT_STEPS)
    _, alone = _run(layout, ScriptedPair(layout, epsilon=0.1, seed=2), state.index(0), SHORT_STEPS)
    assert all(torch.equal(a[:1], b) for a, b in zip(together, alone))


@pytest.mark.parametrize("name", LAYOUT_NAMES)
@pytest.mark.slow
def test_perturbed_games_keep_delivering(name: str) -> None:
    layout = load_layout(name)
    state = _perturbed_state(layout, 6, seed=LAYOUT_NAMES.index(name))
    score, _ = _run(layout, ScriptedPair(layout, epsilon=NOISY_EPSILON, seed=1), state, SOLVE_STEPS)
    assert bool((score >= DELIVERY_REWARD).all()), score


@pytest.mark.parametrize("name", LAYOUT_NAMES)
@pytest.mark.slow
def test_objects_on_counters_do_not_stall_the_pair(name: str) -> None:
    layout = load_layout(name)
    state = initial_state(layout)
    # An onion and a dish on two counters each chef can reach (the same ones when the chefs share the kitchen).
    for chef in range(2):
        counters = _reachable_counters_of(layout, chef)
        state.objects[0, counters[0]] = Obj.ONION
        state.objects[0, counters[-1]] = Obj.DISH
    result = scripted_rollout(layout, steps=SOLVE_STEPS, state=state)
    assert result["soups"][0] >= 2, result


@pytest.mark.parametrize("name", ["cramped_room", "cross", "forced_coordination"])
def test_full_counters_and_odd_hands_do_not_stall_the_pair(name: str) -> None:
    layout = load_layout(name)
    state = initial_state(layout)
    counters = sorted(set(_reachable_counters_of(layout, 0)) | set(_reachable_counters_of(layout, 1)))
    # Every reachable counter but one holds an onion, both chefs hold dishes and the pots are idle with 2 onions.
    for k in counters[1:]:
        state.objects[0, k] = Obj.ONION
    state.held[0] = torch.tensor([Obj.DISH, Obj.DISH], dtype=state.held.dtype)
    for p in layout.pots:
        state.pot_onions[0, layout.cell_index(p)] = ONIONS_PER_SOUP - 1
    result = scripted_rollout(layout, steps=SOLVE_STEPS, state=state)
    assert result["soups"][0] >= 2, result
