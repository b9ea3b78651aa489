"""The pure, batched step function: overcooked_ai's ``get_state_transition`` with ``old_dynamics=True``.

Order of resolution, as in overcooked_ai: (1) interactions, chef 0 first and then chef 1 on the state chef 0 left;
the pot summary used for the "useful dish pickup" rule is taken once, before any interaction; (2) movement, where
chefs that would end on the same cell or swap cells both stay (their orientations still turn); (3) environment
effects: the timestep advances, a pot holding 3 idle onions begins cooking and every cooking soup ticks once.
The rules live in core.sim.cells as plain functions of one chef and one cell, tabulated; a step looks its outcomes
up. On CPU, ``step`` runs core.sim.kernels' compiled loop over the games, which reads the same tables (at the
batches rollouts use, a torch step costs its ~45 operator dispatches, not their arithmetic); on other devices it
runs ``torch_step``, a handful of gathers over the batch. tests/test_sim_kernels.py holds the two equal.
"""

from __future__ import annotations

import torch

from core.errors import Refused
from core.sim.cells import NUM_CELL_CODES, OUTCOME_FIELDS, Outcome, cell_codes, pot_index, rule_tables
from core.sim.constants import DISH_PICKUP_REWARD, NUM_ACTIONS, Action, Obj
from core.sim.layout import Layout
from core.sim.state import State, layout_tensors

_DISH = int(Obj.DISH)
# Columns of the outcome table, in Outcome's order.
_HAND, _CELL, _SPARSE, _SHAPED, _TAKES_DISH, _COUNTER_DISHES, _HAND_DISHES = range(OUTCOME_FIELDS)
assert Outcome._fields[_HAND_DISHES] == "hand_dishes"


def _count(mask: torch.Tensor) -> torch.Tensor:
    """Row-wise number of true entries (int32); summing an int8 view is the fastest reduction on CPU here."""
    return mask.view(torch.int8).sum(1, dtype=torch.int32)


def step(
    layout: Layout, state: State, actions: torch.Tensor, *, validate: bool = True
) -> tuple[State, torch.Tensor, torch.Tensor]:
    """Advance every game in the batch by one joint action.

    Args:
        layout: the kitchen all games are played in.
        state: the current batch of states (not modified).
        actions: (B, 2) integer ``Action`` of each chef.
        validate: check that every action is in 0..5 (on CUDA this waits for the device; trainers whose actions
            come from a 6-way categorical may turn it off).

    Returns:
        ``(next_state, sparse_reward_by_agent, shaped_reward_by_agent)``, the rewards as (B, 2) int64.
    """
    actions = actions.to(device=state.device, dtype=torch.long)
    if actions.shape != (state.batch_size, 2):
        raise Refused(f"actions must have shape ({state.batch_size}, 2), got {tuple(actions.shape)}")
    if state.device.type == "cpu":  # one compiled loop over the games (core.sim.kernels); it checks every action
        from core.sim import kernels

        return kernels.step(layout, state, actions)
    if validate and bool(((actions < 0) | (actions >= NUM_ACTIONS)).any()):
        raise Refused(f"actions must be integers in 0..{NUM_ACTIONS - 1} (north, south, east, west, stay, interact)")
    return torch_step(layout, state, actions)


def torch_step(layout: Layout, state: State, actions: torch.Tensor) -> tuple[State, torch.Tensor, torch.Tensor]:
    """``step`` in torch operations, for any device (the compiled CPU path is checked against it); ``actions``
    (B, 2) int64 on the state's device, already checked."""
    tables = layout_tensors(layout, state.device)
    rules = rule_tables(state.device)
    pos, ori, held = state.pos, state.ori, state.held

    # overcooked_ai's get_pot_states() is evaluated once, before the chefs interact: the ready, cooking and partially
    # filled pots count for the "useful dish pickup" rule. Pot-wide rules read only the pot columns.
    pot_rows = pot_index(state.pot_onions.index_select(1, tables.pot_cells),
                         state.pot_tick.index_select(1, tables.pot_cells))
    counted_pots = rules.pot_counts[pot_rows].sum(1)
    counter_dishes = _count(state.objects == _DISH)
    hand_dishes = _count(held == _DISH)

    # Chefs do not move while interactions resolve, so both chefs' targets, what they face and the rows of the
    # outcome table (but for the faced cell's code) are looked up at once. Only chef 1's faced cell can have been
    # changed by chef 0: when both face the same cell, chef 1 sees the code chef 0 left there.
    targets = tables.facing.index_select(0, (pos * 4 + ori).view(-1)).view(-1, 2)
    terrains = tables.terrain.index_select(0, targets.view(-1)).view(-1, 2) * (actions == int(Action.INTERACT))
    rows = (terrains * len(Obj) + held).mul_(NUM_CELL_CODES)
    faced = cell_codes(state.objects.gather(1, targets), state.pot_onions.gather(1, targets),
                       state.pot_tick.gather(1, targets))
    first = rules.outcome.index_select(0, rows[:, 0] + faced[:, 0])
    same_cell = targets[:, 0] == targets[:, 1]
    second = rules.outcome.index_select(
        0, rows[:, 1] + torch.where(same_cell, first[:, _CELL], faced[:, 1]))
    outcome = torch.stack((first, second), dim=1)  # (B, 2, fields)

    # is_dish_pickup_useful: no dish on any counter now, and fewer dishes in hands now than counted pots (chef 1's
    # rule sees the counters and hands as chef 0 left them).
    useful = torch.stack((
        (counter_dishes == 0) & (hand_dishes < counted_pots),
        (counter_dishes + first[:, _COUNTER_DISHES] == 0) & (hand_dishes + first[:, _HAND_DISHES] < counted_pots),
    ), dim=1)
    sparse = outcome[:, :, _SPARSE].contiguous()
    shaped = outcome[:, :, _TAKES_DISH] * useful * DISH_PICKUP_REWARD + outcome[:, :, _SHAPED]

    # The faced cells as the chefs left them (chef 1's code is the final one where they share a cell).
    left = torch.stack((torch.where(same_cell, second[:, _CELL], first[:, _CELL]), second[:, _CELL]), dim=1)
    contents = rules.contents.index_select(0, left.view(-1)).view(-1, 2, 3)
    objects = state.objects.clone().scatter_(1, targets, contents[:, :, 0])
    pot_onions = state.pot_onions.clone().scatter_(1, targets, contents[:, :, 1])
    pot_tick = state.pot_tick.clone().scatter_(1, targets, contents[:, :, 2])
    held = outcome[:, :, _HAND].to(held.dtype)

    # Movement with overcooked_ai's collision rule.
    moved = tables.move.view(-1).index_select(0, (pos * NUM_ACTIONS + actions).view(-1)).view(-1, 2)
    collide = (moved[:, 0] == moved[:, 1]) | ((moved[:, 0] == pos[:, 1]) & (moved[:, 1] == pos[:, 0]))
    new_pos = torch.where(collide.unsqueeze(1), pos, moved)
    new_ori = torch.where(actions < int(Action.STAY), actions, ori)

    # Environment effects: an idle pot with 3 onions begins cooking, then every cooking soup ticks.
    cooked = rules.pot_tick[pot_index(pot_onions.index_select(1, tables.pot_cells),
                                      pot_tick.index_select(1, tables.pot_cells))]
    pot_tick.index_copy_(1, tables.pot_cells, cooked)

    next_state = State(
        pos=new_pos,
        ori=new_ori,
        held=held,
        objects=objects,
        pot_onions=pot_onions,
        pot_tick=pot_tick,
        timestep=state.timestep + 1,
    )
    return next_state, sparse, shaped
