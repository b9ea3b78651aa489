"""The compiled CPU step and encoder (core/sim/kernels.py) against the torch path they replace on CPU: the same next
states, rewards and observations, bit for bit, from random mid-game states on all ten layouts; and bad input refused
with the reason, never read out of a table."""

from __future__ import annotations

import random
from dataclasses import replace

import pytest
import torch

from core.errors import Refused
from core.sim.constants import Action, Obj
from core.sim.dynamics import step, torch_step
from core.sim.encoding import _encoder_tables, encode, torch_encode
from core.sim.interop import state_from_dicts
from core.sim.layouts import LAYOUT_NAMES, load_layout
from core.sim.state import State, initial_state
from tests.reference import random_state_dict

GAMES, STEPS, HORIZON = 48, 250, 400


def _reference_encoding(layout, state: State, dtype: torch.dtype) -> torch.Tensor:
    out = torch.empty(state.batch_size, 2, 26, layout.height, layout.width, dtype=dtype)
    return torch_encode(state, HORIZON, _encoder_tables(layout, torch.device("cpu"), dtype), out)


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_compiled_step_and_encoding_equal_the_torch_path(name: str) -> None:
    layout = load_layout(name)
    rng = random.Random(name)
    generator = torch.Generator().manual_seed(len(name))
    dicts = [random_state_dict(layout, rng, horizon=HORIZON) for _ in range(GAMES)]
    ours = state_from_dicts(layout, dicts)
    reference = ours.clone()
    rewarded = shaped_total = 0
    for t in range(STEPS):
        actions = torch.randint(0, 6, (GAMES, 2), generator=generator)
        actions[torch.rand(GAMES, 2, generator=generator) < 0.4] = int(Action.INTERACT)  # reach every rule
        ours, sparse, shaped = step(layout, ours, actions)
        reference, ref_sparse, ref_shaped = torch_step(layout, reference, actions)
        assert ours.equal(reference), f"{name}: states differ after step {t}"
        assert torch.equal(sparse, ref_sparse) and torch.equal(shaped, ref_shaped), f"{name}: rewards, step {t}"
        for dtype in (torch.uint8, torch.float32):
            assert torch.equal(encode(layout, ours, horizon=HORIZON, dtype=dtype),
                               _reference_encoding(layout, reference, dtype)), f"{name}: {dtype} obs, step {t}"
        rewarded += int(sparse.sum())
        shaped_total += int(shaped.sum())
    assert shaped_total > 0, f"{name}: no shaped reward in {STEPS} steps: the rules were hardly exercised"
    assert (ours.timestep >= HORIZON - 40).any() or STEPS < 40  # the urgency channel was drawn too


def test_soups_are_delivered_the_same() -> None:
    """The sparse reward path: chefs holding soups next to the serving cell deliver on both paths."""
    layout = load_layout("cramped_room")
    rng = random.Random(3)
    delivered = 0
    for _ in range(40):
        dicts = [random_state_dict(layout, rng) for _ in range(64)]
        state = state_from_dicts(layout, dicts)
        actions = torch.full((64, 2), int(Action.INTERACT))
        ours, sparse, _ = step(layout, state, actions)
        reference, ref_sparse, _ = torch_step(layout, state, actions)
        assert ours.equal(reference) and torch.equal(sparse, ref_sparse)
        delivered += int((sparse > 0).sum())
    assert delivered > 0


def test_state_changed_after_a_compiled_step_is_read_again() -> None:
    """The kernel keeps the numpy views of the states it makes; a field changed in place or reassigned since is
    what the next step reads."""
    layout = load_layout("coordination_ring")
    counter = next(i for i in range(layout.num_cells) if layout.symbol_at(layout.cell_at(i)) == "X")
    state, _, _ = step(layout, initial_state(layout, 2), torch.zeros(2, 2, dtype=torch.long))
    state.objects[0, counter] = int(Obj.ONION)  # in place
    state.held = torch.tensor([[int(Obj.DISH), 0], [0, int(Obj.ONION)]], dtype=torch.int8)  # reassigned
    actions = torch.full((2, 2), int(Action.STAY))
    ours, _, _ = step(layout, state, actions)
    reference, _, _ = torch_step(layout, state, actions)
    assert ours.equal(reference)
    assert int(ours.objects[0, counter]) == int(Obj.ONION) and int(ours.held[0, 0]) == int(Obj.DISH)
    assert torch.equal(encode(layout, state, horizon=HORIZON), _reference_encoding(layout, state, torch.uint8))


def test_other_integer_dtypes_and_strided_fields_give_the_same_step() -> None:
    layout = load_layout("cross")
    rng = random.Random(1)
    state = state_from_dicts(layout, [random_state_dict(layout, rng) for _ in range(16)])
    fields = {name: value for name, value in vars(state).items() if not name.startswith("_")}
    wide = State(**{name: value.to(torch.int32) for name, value in fields.items()})
    strided = State(**{name: torch.stack((value, value), dim=-1)[..., 0] for name, value in fields.items()})
    assert not strided.objects.is_contiguous()
    actions = torch.randint(0, 6, (16, 2), generator=torch.Generator().manual_seed(0))
    expected, sparse, shaped = torch_step(layout, state, actions)
    for variant in (wide, strided):
        ours, s, h = step(layout, variant, actions.to(torch.int32))
        assert ours.equal(expected) and torch.equal(s, sparse) and torch.equal(h, shaped)


@pytest.mark.parametrize(("field", "value", "reason"), [
    ("pos", 10_000, "position is not a cell"),
    ("pos", -1, "position is not a cell"),
    ("ori", 7, "orientation"),
    ("held", 9, "held object"),
    ("objects", 11, "out of range"),
    ("pot_tick", 99, "out of range"),
])
def test_a_corrupt_state_is_refused_with_the_reason(field: str, value: int, reason: str) -> None:
    layout = load_layout("coordination_ring")
    state = initial_state(layout, 3)
    bad = getattr(state, field).clone()
    bad.view(-1)[bad.numel() // 2 if field in ("objects", "pot_tick") else 2] = value
    if field == "pot_tick":  # on a pot cell, where the kernels read ticks
        bad = getattr(state, field).clone()
        bad[:, layout.cell_index(layout.pots[0])] = value
    if field == "objects":  # on a chef's faced cell
        bad = getattr(state, field).clone()
        bad[:, :] = value
    corrupt = replace(state, **{field: bad})
    with pytest.raises(Refused, match=reason):
        step(layout, corrupt, torch.zeros(3, 2, dtype=torch.long))
    with pytest.raises(Refused, match=reason):
        encode(layout, corrupt, horizon=HORIZON)


def test_actions_out_of_range_are_refused_even_unvalidated() -> None:
    layout = load_layout("coordination_ring")
    state = initial_state(layout, 2)
    for bad in (6, -1):
        with pytest.raises(Refused, match=r"actions must be integers in 0\.\.5"):
            step(layout, state, torch.tensor([[0, bad], [1, 1]]), validate=False)
