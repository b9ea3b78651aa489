"""Cell codes and the rule tables the batched step and the encoder look up instead of computing masks.

A cell's contents, the object on it (``Obj``; for a chef's cell, what the chef holds), the onions of its soup and the
soup's cooking tick, fit one small integer, its *cell code*::

    code = (obj * (ONIONS_PER_SOUP + 1) + onions) * TICKS + tick + 1       # tick in IDLE_TICK..COOK_TIME

so every rule that depends on one cell is a table indexed by codes: what an interacting chef's hand and the cell
become (``interaction_outcome``, the game's rules written once, case by case), how a pot cooks in a step
(``pot_after_cooking``), which pots count for the "useful dish" rule, and the cell's observation channels 16-24
(``cell_channels``). At small batches the step's cost is the number of torch operations, not their size: one table
lookup replaces a dozen masks. The tables are built once per device from these pure functions.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import torch

from core.sim.constants import (
    COOK_TIME,
    DELIVERY_REWARD,
    IDLE_TICK,
    ONIONS_PER_SOUP,
    PLACEMENT_IN_POT_REW,
    SOUP_PICKUP_REWARD,
    Obj,
)
from core.sim.layout import Terrain

TICKS = COOK_TIME - IDLE_TICK + 1
"""Cooking ticks a cell can hold, IDLE_TICK..COOK_TIME."""
ONION_COUNTS = ONIONS_PER_SOUP + 1
NUM_CELL_CODES = len(Obj) * ONION_COUNTS * TICKS
NUM_TERRAINS = len(Terrain)


def cell_code(obj: int, onions: int, tick: int) -> int:
    """The code of a cell holding ``obj`` and a soup of ``onions`` onions at cooking tick ``tick``."""
    return (obj * ONION_COUNTS + onions) * TICKS + tick - IDLE_TICK


def cell_contents(code: int) -> tuple[int, int, int]:
    """(obj, onions, tick) of a cell code."""
    rest, tick = divmod(code, TICKS)
    obj, onions = divmod(rest, ONION_COUNTS)
    return obj, onions, tick + IDLE_TICK


class Outcome(NamedTuple):
    """What one chef's action does to its hand and to the cell it faces, and what it earns."""

    hand: int
    """``Obj`` in the chef's hand afterwards."""
    cell: int
    """Code of the faced cell afterwards."""
    sparse: int
    """Sparse reward (a delivered soup)."""
    shaped: int
    """Shaped reward, except the dish pickup's, which depends on the whole kitchen (``takes_dish``)."""
    takes_dish: int
    """1 where the chef takes a dish from a dispenser (shaped reward when the dish is useful)."""
    counter_dishes: int
    """Change in the number of dishes lying on counters."""
    hand_dishes: int
    """Change in the number of dishes in the chefs' hands."""


OUTCOME_FIELDS = len(Outcome._fields)


def interaction_outcome(terrain: int, hand: int, obj: int, onions: int, tick: int) -> Outcome:
    """overcooked_ai's old-dynamics interaction of a chef holding ``hand`` with the cell it faces (``terrain``,
    ``obj`` on it, a soup of ``onions`` at ``tick``). ``Terrain.FLOOR`` also stands for "does not interact"."""
    cell, new_hand, sparse, shaped, takes_dish = cell_code(obj, onions, tick), hand, 0, 0, 0
    empty = hand == Obj.EMPTY
    if terrain == Terrain.COUNTER and not empty and obj == Obj.EMPTY:  # drop
        cell, new_hand = cell_code(hand, onions, tick), Obj.EMPTY
    elif terrain == Terrain.COUNTER and empty and obj != Obj.EMPTY:  # pick up
        cell, new_hand = cell_code(Obj.EMPTY, onions, tick), obj
    elif terrain == Terrain.ONION_DISPENSER and empty:
        new_hand = Obj.ONION
    elif terrain == Terrain.DISH_DISPENSER and empty:
        new_hand, takes_dish = Obj.DISH, 1
    elif terrain == Terrain.POT and hand == Obj.DISH and tick >= COOK_TIME:  # take the soup
        cell, new_hand, shaped = cell_code(obj, 0, IDLE_TICK), Obj.SOUP, SOUP_PICKUP_REWARD
    elif terrain == Terrain.POT and hand == Obj.ONION and tick < 0 and onions < ONIONS_PER_SOUP:  # add an onion
        cell, new_hand, shaped = cell_code(obj, onions + 1, tick), Obj.EMPTY, PLACEMENT_IN_POT_REW
    elif terrain == Terrain.SERVING and hand == Obj.SOUP:  # deliver
        new_hand, sparse = Obj.EMPTY, DELIVERY_REWARD
    counter_dishes = 0
    if terrain == Terrain.COUNTER:
        counter_dishes = int(cell_contents(cell)[0] == Obj.DISH) - int(obj == Obj.DISH)
    hand_dishes = int(new_hand == Obj.DISH) - int(hand == Obj.DISH)
    return Outcome(int(new_hand), cell, sparse, shaped, takes_dish, counter_dishes, hand_dishes)


def interaction_index(terrain: int, hand: int, code: int) -> int:
    """Row of ``interaction_outcome``'s table for a chef on ``terrain`` (FLOOR: not interacting) holding ``hand``
    facing a cell of code ``code``."""
    return (terrain * len(Obj) + hand) * NUM_CELL_CODES + code


def pot_after_cooking(onions: int, tick: int) -> int:
    """The tick of a pot after a step's environment effects: an idle pot with 3 onions begins cooking (tick 0), then
    every cooking soup ticks once, up to ``COOK_TIME``."""
    idle = tick < 0
    begins = idle and onions == ONIONS_PER_SOUP
    if begins:
        tick = 0
    return tick + 1 if (begins or not idle) and tick < COOK_TIME else tick


def counts_for_dishes(onions: int, tick: int) -> int:
    """1 for a pot overcooked_ai's ``get_pot_states`` lists as ready, cooking or partially full (1-2 idle onions): the
    pots the "useful dish pickup" rule counts. An idle full pot does not count."""
    return int(onions > 0 and (tick >= 0 or onions < ONIONS_PER_SOUP))


def cell_channels(obj: int, onions: int, tick: int) -> tuple[int, ...]:
    """Observation channels 16-24 (onions_in_pot .. tomatoes) of a cell; ``obj`` is what lies on it or is held there."""
    started = tick >= 0
    soup = obj == Obj.SOUP  # a finished soup outside a pot
    return (
        0 if started else onions,  # onions_in_pot (idle pots)
        0,  # tomatoes_in_pot
        (onions if started else 0) + (ONIONS_PER_SOUP if soup else 0),  # onions_in_soup
        0,  # tomatoes_in_soup
        COOK_TIME - tick if started else 0,  # soup_cook_time_remaining
        int(tick >= COOK_TIME) + int(soup),  # soup_done
        int(obj == Obj.DISH),  # dishes
        int(obj == Obj.ONION),  # onions
        0,  # tomatoes
    )


class RuleTables(NamedTuple):
    """The tables of one device (see the module docstring)."""

    outcome: torch.Tensor
    """(terrains * objects * cell codes, OUTCOME_FIELDS) int64, rows at ``interaction_index``."""
    contents: torch.Tensor
    """(cell codes, 3) int8: obj, onions, tick."""
    pot_tick: torch.Tensor
    """(onions * ticks,) int8: the tick after cooking, at ``onions * TICKS + tick + 1``."""
    pot_counts: torch.Tensor
    """(onions * ticks,) int32: ``counts_for_dishes`` at the same index."""
    channels: torch.Tensor
    """(2 * cell codes, 10) uint8: channels 16-25 of a cell code, plus ``NUM_CELL_CODES`` where the urgency is on."""


@lru_cache(maxsize=8)
def _rule_tables(device: str) -> RuleTables:
    codes = [cell_contents(code) for code in range(NUM_CELL_CODES)]
    outcome = [interaction_outcome(terrain, hand, *contents)
               for terrain in range(NUM_TERRAINS) for hand in range(len(Obj)) for contents in codes]
    pots = [(onions, tick) for onions in range(ONION_COUNTS) for tick in range(IDLE_TICK, COOK_TIME + 1)]
    channels = [cell_channels(*contents) + (urgent,) for urgent in (0, 1) for contents in codes]
    return RuleTables(
        outcome=torch.tensor(outcome, dtype=torch.long, device=device),
        contents=torch.tensor(codes, dtype=torch.int8, device=device),
        pot_tick=torch.tensor([pot_after_cooking(*p) for p in pots], dtype=torch.int8, device=device),
        pot_counts=torch.tensor([counts_for_dishes(*p) for p in pots], dtype=torch.int32, device=device),
        channels=torch.tensor(channels, dtype=torch.uint8, device=device),
    )


def rule_tables(device: torch.device) -> RuleTables:
    """The (cached) rule tables on ``device``."""
    return _rule_tables(str(device))


def cell_codes(objects: torch.Tensor, onions: torch.Tensor, ticks: torch.Tensor) -> torch.Tensor:
    """Batched ``cell_code`` (int64) of int8 object, onion and tick tensors of one shape."""
    return (objects * ONION_COUNTS + onions).long().mul_(TICKS).add_(ticks).add_(-IDLE_TICK)


def pot_index(onions: torch.Tensor, ticks: torch.Tensor) -> torch.Tensor:
    """Index into ``RuleTables.pot_tick`` and ``pot_counts`` (int64) of int8 onion and tick tensors."""
    return onions.long().mul_(TICKS).add_(ticks).add_(-IDLE_TICK)
