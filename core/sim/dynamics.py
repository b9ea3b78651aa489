"""The pure, batched step function: overcooked_ai's ``get_state_transition`` with ``old_dynamics=True``.

Order of resolution, as in overcooked_ai: (1) interactions, chef 0 first and then chef 1 on the state chef 0 left;
the pot summary used for the "useful dish pickup" rule is taken once, before any interaction; (2) movement, where
chefs that would end on the same cell or swap cells both stay (their orientations still turn); (3) environment
effects: the timestep advances, a pot holding 3 idle onions begins cooking and every cooking soup ticks once.
Everything is boolean masks over the batch; the only Python loop is over the two chefs.
"""

from __future__ import annotations

import torch

from core.errors import Refused
from core.sim.constants import (
    COOK_TIME,
    DELIVERY_REWARD,
    DISH_PICKUP_REWARD,
    IDLE_TICK,
    NUM_ACTIONS,
    ONIONS_PER_SOUP,
    PLACEMENT_IN_POT_REW,
    SOUP_PICKUP_REWARD,
    Action,
    Obj,
)
from core.sim.layout import Layout, Terrain
from core.sim.state import State, layout_tensors

_EMPTY, _ONION, _DISH, _SOUP = int(Obj.EMPTY), int(Obj.ONION), int(Obj.DISH), int(Obj.SOUP)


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
    tables = layout_tensors(layout, state.device)
    actions = actions.to(device=state.device, dtype=torch.long)
    if actions.shape != (state.batch_size, 2):
        raise Refused(f"actions must have shape ({state.batch_size}, 2), got {tuple(actions.shape)}")
    if validate and bool(((actions < 0) | (actions >= NUM_ACTIONS)).any()):
        raise Refused(f"actions must be integers in 0..{NUM_ACTIONS - 1} (north, south, east, west, stay, interact)")
    pos, ori = state.pos, state.ori
    held = state.held.clone()
    objects = state.objects.clone()
    pot_onions = state.pot_onions.clone()
    pot_tick = state.pot_tick.clone()

    # overcooked_ai's get_pot_states() is evaluated once, before the chefs interact: count the ready, cooking and
    # partially filled (1-2 idle onions) pots; an idle 3-onion pot does not count.
    # (Pot-wide rules read only the pot columns: whole-grid ops dominate the cost of large batches.)
    onions_by_pot = pot_onions.index_select(1, tables.pot_cells)
    ticks_by_pot = pot_tick.index_select(1, tables.pot_cells)
    non_empty_pots = _count(onions_by_pot.gt(0) & (ticks_by_pot.ge(0) | onions_by_pot.lt(ONIONS_PER_SOUP)))
    # Dishes on counters, kept up to date as the chefs interact (cheaper than re-scanning every counter).
    counter_dishes = _count(objects == _DISH)

    # Chefs do not move while interactions resolve, so both chefs' targets (and what kind of cell each faces) can
    # be looked up at once; only the objects and pots they act on must be read chef by chef.
    interact = actions == int(Action.INTERACT)
    targets = tables.facing.index_select(0, (pos * 4 + ori).view(-1)).view(-1, 2)
    terrains = tables.terrain.index_select(0, targets.view(-1)).view(-1, 2)
    at_counter = interact & (terrains == int(Terrain.COUNTER))
    at_onion_dispenser = interact & (terrains == int(Terrain.ONION_DISPENSER))
    at_dish_dispenser = interact & (terrains == int(Terrain.DISH_DISPENSER))
    at_pot = interact & (terrains == int(Terrain.POT))
    at_serving = interact & (terrains == int(Terrain.SERVING))
    potted, useful_dishes, soups_taken, delivered = [], [], [], []
    for chef in range(2):
        target_col = targets[:, chef : chef + 1]
        hand = held[:, chef].clone()  # a copy: held[:, chef] is overwritten below
        on_counter = objects.gather(1, target_col).squeeze(1)
        onions = pot_onions.gather(1, target_col).squeeze(1)
        tick = pot_tick.gather(1, target_col).squeeze(1)
        empty_hand = hand == _EMPTY

        drop = at_counter[:, chef] & ~empty_hand & (on_counter == _EMPTY)
        pick_up = at_counter[:, chef] & empty_hand & (on_counter != _EMPTY)
        take_onion = at_onion_dispenser[:, chef] & empty_hand
        take_dish = at_dish_dispenser[:, chef] & empty_hand
        take_soup = at_pot[:, chef] & (hand == _DISH) & (tick >= COOK_TIME)
        add_onion = at_pot[:, chef] & (hand == _ONION) & (tick < 0) & (onions < ONIONS_PER_SOUP)
        deliver = at_serving[:, chef] & (hand == _SOUP)

        # is_dish_pickup_useful: no dish on any counter now, and fewer dishes in hands now than non-empty pots.
        dish_useful = (counter_dishes == 0) & (_count(held == _DISH) < non_empty_pots)

        new_hand = torch.where(drop | add_onion | deliver, _EMPTY, hand)
        new_hand = torch.where(pick_up, on_counter, new_hand)
        new_hand = torch.where(take_onion, _ONION, new_hand)
        new_hand = torch.where(take_dish, _DISH, new_hand)
        held[:, chef] = torch.where(take_soup, _SOUP, new_hand)

        if chef == 0:  # chef 1's dish rule sees the counters as chef 0 left them
            counter_dishes = counter_dishes + (drop & (hand == _DISH)).int() - (pick_up & (on_counter == _DISH)).int()
        new_counter = torch.where(drop, hand, torch.where(pick_up, _EMPTY, on_counter))
        objects.scatter_(1, target_col, new_counter.unsqueeze(1))
        new_onions = torch.where(take_soup, 0, onions + add_onion.to(onions.dtype))
        pot_onions.scatter_(1, target_col, new_onions.unsqueeze(1))
        pot_tick.scatter_(1, target_col, torch.where(take_soup, IDLE_TICK, tick).unsqueeze(1))

        potted.append(add_onion)
        useful_dishes.append(take_dish & dish_useful)
        soups_taken.append(take_soup)
        delivered.append(deliver)
    sparse = torch.stack(delivered, dim=1).long() * DELIVERY_REWARD
    shaped = (
        torch.stack(potted, dim=1).long() * PLACEMENT_IN_POT_REW
        + torch.stack(useful_dishes, dim=1).long() * DISH_PICKUP_REWARD
        + torch.stack(soups_taken, dim=1).long() * SOUP_PICKUP_REWARD
    )

    # Movement with overcooked_ai's collision rule.
    moved = tables.move.view(-1).index_select(0, (pos * NUM_ACTIONS + actions).view(-1)).view(-1, 2)
    collide = (moved[:, 0] == moved[:, 1]) | ((moved[:, 0] == pos[:, 1]) & (moved[:, 1] == pos[:, 0]))
    new_pos = torch.where(collide.unsqueeze(1), pos, moved)
    new_ori = torch.where(actions < int(Action.STAY), actions, ori)

    # Environment effects: an idle pot with 3 onions begins cooking (tick 0), then every cooking soup ticks.
    onions_by_pot = pot_onions.index_select(1, tables.pot_cells)
    ticks_by_pot = pot_tick.index_select(1, tables.pot_cells)
    idle = ticks_by_pot < 0
    begin = idle & (onions_by_pot == ONIONS_PER_SOUP)
    cooking = (begin | ~idle) & (ticks_by_pot < COOK_TIME)
    pot_tick.index_copy_(1, tables.pot_cells, torch.where(begin, 0, ticks_by_pot) + cooking.to(pot_tick.dtype))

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
