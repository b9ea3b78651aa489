"""Unit perturbations: enumeration, application, distance, JSON, and every bad-input case."""

from __future__ import annotations

import json

import pytest
import torch

from core.sim.constants import COOK_TIME, IDLE_TICK, Obj
from core.sim.dynamics import step
from core.sim.encoding import CHANNEL, encode
from core.sim.layouts import LAYOUT_NAMES, load_layout
from core.sim.perturb import (
    UnitPerturbation,
    apply_perturbations,
    diff_as_units,
    enumerate_unit_perturbations,
    perturbation_distance,
    units_from_json,
    units_to_json,
)
from core.sim.state import initial_state

U = UnitPerturbation


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_enumeration_covers_reachable_counters_and_pots(name: str) -> None:
    layout = load_layout(name)
    units = enumerate_unit_perturbations(layout)
    counters = {u.cell for u in units if u.kind != "pot_onions"}
    pots = {u.cell for u in units if u.kind == "pot_onions"}
    assert counters == set(layout.reachable_counters)
    assert pots == set(layout.reachable_pots)
    assert len(units) == 2 * len(counters) + 3 * len(pots)
    assert len(set(units)) == len(units)


def test_enumeration_skips_occupied_cells() -> None:
    ring = load_layout("coordination_ring")
    state = apply_perturbations(ring, initial_state(ring), [U("onion", 2, 2), U("pot_onions", 3, 0, 2)])
    cells = {u.cell for u in enumerate_unit_perturbations(ring, state)}
    assert (2, 2) not in cells and (3, 0) not in cells
    assert len(enumerate_unit_perturbations(ring, state)) == len(enumerate_unit_perturbations(ring)) - 2 - 3


def test_apply_is_pure_and_sets_objects() -> None:
    ring = load_layout("coordination_ring")
    base = initial_state(ring, 3)
    before = base.clone()
    out = apply_perturbations(ring, base, [U("onion", 2, 2), U("dish", 0, 1), U("pot_onions", 4, 1, 2)])
    assert base.equal(before)
    assert (out.objects[:, ring.cell_index((2, 2))] == Obj.ONION).all()
    assert (out.objects[:, ring.cell_index((0, 1))] == Obj.DISH).all()
    assert (out.pot_onions[:, ring.cell_index((4, 1))] == 2).all()
    assert (out.pot_tick[:, ring.cell_index((4, 1))] == IDLE_TICK).all()
    assert perturbation_distance(ring, base.index(0), out.index(0)) == 3


def test_three_onions_start_cooking_and_change_soup_channels() -> None:
    ring = load_layout("coordination_ring")
    base = initial_state(ring)
    out = apply_perturbations(ring, base, [U("pot_onions", 3, 0, 3)])
    delta = encode(ring, out, horizon=400).long() - encode(ring, base, horizon=400).long()
    changed = {int(c) for c in delta[0, 0].abs().sum((1, 2)).nonzero().flatten()}
    assert changed == {CHANNEL["onions_in_soup"], CHANNEL["soup_cook_time_remaining"]}
    # and it cooks to a ready soup after COOK_TIME steps, like any pot the chefs filled
    state = out
    for _ in range(COOK_TIME):
        state, _, _ = step(ring, state, torch.full((1, 2), 4))
    assert int(state.pot_tick[0, ring.cell_index((3, 0))]) == COOK_TIME


def test_json_round_trip_and_count_default() -> None:
    units = [U("onion", 2, 2), U("pot_onions", 3, 0, 3)]
    assert units_from_json(units_to_json(units)) == units
    assert units_from_json('[{"kind": "dish", "x": 0, "y": 1}]') == [U("dish", 0, 1)]
    assert units_from_json({"units": [{"kind": "dish", "x": 0, "y": 1}]}) == [U("dish", 0, 1)]
    assert json.loads(units_to_json(units))[1] == {"kind": "pot_onions", "x": 3, "y": 0, "count": 3}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("not json", "not valid JSON"),
        ('{"kind": "onion"}', "JSON list"),
        ('[{"kind": "tomato", "x": 1, "y": 0}]', "kind must be one of"),
        ('[{"kind": "onion", "x": 1}]', "missing 'y'"),
        ('[{"kind": "onion", "x": 1.5, "y": 0}]', "x must be an integer"),
        ('[{"kind": "onion", "x": 1, "y": 0, "colour": "red"}]', "unknown keys"),
        ('[{"kind": "pot_onions", "x": 3, "y": 0, "count": 4}]', "1 to 3 onions"),
        ('[{"kind": "pot_onions", "x": 3, "y": 0, "count": 0}]', "1 to 3 onions"),
        ('[{"kind": "dish", "x": 0, "y": 1, "count": 2}]', "count must be 1"),
    ],
)
def test_bad_json_is_rejected(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        units_from_json(text)


@pytest.mark.parametrize(
    ("units", "message"),
    [
        ([U("onion", 9, 9)], "off the 5x5 grid"),
        ([U("onion", 1, 1)], r"\(1, 1\) is not a counter \(it is floor\)"),
        ([U("dish", 3, 0)], "is not a counter"),
        ([U("pot_onions", 2, 2, 1)], r"\(2, 2\) is not a pot"),
        ([U("onion", 0, 0)], "not reachable"),
        ([U("onion", 2, 2), U("dish", 2, 2)], "two units on one cell"),
        ([U("pot_onions", 3, 0, 5)], "1 to 3 onions"),
    ],
)
def test_bad_units_raise_and_change_nothing(units, message) -> None:
    ring = load_layout("coordination_ring")
    state = initial_state(ring, 2)
    before = state.clone()
    with pytest.raises(ValueError, match=message):
        apply_perturbations(ring, state, units)
    assert state.equal(before)


def test_occupied_counter_and_non_empty_pot_are_refused() -> None:
    ring = load_layout("coordination_ring")
    state = apply_perturbations(ring, initial_state(ring), [U("onion", 2, 2), U("pot_onions", 3, 0, 1)])
    before = state.clone()
    with pytest.raises(ValueError, match="counter is occupied"):
        apply_perturbations(ring, state, [U("dish", 2, 2)])
    with pytest.raises(ValueError, match="pot is not empty"):
        apply_perturbations(ring, state, [U("pot_onions", 3, 0, 2)])
    assert state.equal(before)


def test_distance_rejects_states_no_unit_reaches() -> None:
    ring = load_layout("coordination_ring")
    base = initial_state(ring)
    moved, _, _ = step(ring, base, torch.tensor([[1, 4]]))
    with pytest.raises(ValueError, match="the states differ in"):
        perturbation_distance(ring, base, moved)
    soup_on_counter = base.clone()
    soup_on_counter.objects[0, ring.cell_index((2, 2))] = int(Obj.SOUP)
    with pytest.raises(ValueError, match="no unit perturbation does"):
        diff_as_units(ring, base, soup_on_counter)
    assert perturbation_distance(ring, base, base) == 0
