"""Named constants of the Overcooked game (overcooked_ai, ``old_dynamics=True``, onion-only soups)."""

from __future__ import annotations

from enum import IntEnum


class Action(IntEnum):
    """The six chef actions, in overcooked_ai's ``Action.ALL_ACTIONS`` order."""

    NORTH = 0
    SOUTH = 1
    EAST = 2
    WEST = 3
    STAY = 4
    INTERACT = 5


class Direction(IntEnum):
    """Facing directions, in overcooked_ai's ``Direction.ALL_DIRECTIONS`` order (same indices as the moves)."""

    NORTH = 0
    SOUTH = 1
    EAST = 2
    WEST = 3


class Obj(IntEnum):
    """What a chef holds or what lies on a counter. Soups outside pots are always finished 3-onion soups."""

    EMPTY = 0
    ONION = 1
    DISH = 2
    SOUP = 3


# (dx, dy) of each direction; y grows downwards as in overcooked_ai.
DIRECTION_DELTAS: tuple[tuple[int, int], ...] = ((0, -1), (0, 1), (1, 0), (-1, 0))
# overcooked_ai's tuple form of each direction, e.g. NORTH == (0, -1).
DIRECTION_TUPLES: tuple[tuple[int, int], ...] = DIRECTION_DELTAS

NUM_ACTIONS = len(Action)
NUM_CHEFS = 2
ONIONS_PER_SOUP = 3  # Recipe.MAX_NUM_INGREDIENTS and the only order: three onions
COOK_TIME = 20  # steps a 3-onion soup cooks (overcooked_ai's default recipe time)
DELIVERY_REWARD = 20  # sparse reward of a delivered 3-onion soup
PLACEMENT_IN_POT_REW = 3  # shaped: an ingredient put into a pot
DISH_PICKUP_REWARD = 3  # shaped: a "useful" dish taken from a dispenser
SOUP_PICKUP_REWARD = 5  # shaped: a finished soup taken out of a pot with a dish
URGENCY_STEPS = 40  # the urgency channel is on when horizon - timestep < URGENCY_STEPS
IDLE_TICK = -1  # cooking tick of a soup that has not started cooking
DEFAULT_HORIZON = 400  # training horizon (human_aware_rl); evaluation games use 800

OBJECT_NAMES = {Obj.ONION: "onion", Obj.DISH: "dish", Obj.SOUP: "soup"}
OBJECT_BY_NAME = {name: code for code, name in OBJECT_NAMES.items()}

# The observation's channel layout (core.sim.encoding names every channel; these are what the encoders index).
NUM_CHANNELS = 26
OWN_LOC, OTHER_LOC, OWN_ORIENTATION, OTHER_ORIENTATION = 0, 1, 2, 6  # orientations: four channels each
FIRST_SHARED_CHANNEL = 10  # pot_loc: the terrain channels, the same in both perspectives
FIRST_DYNAMIC_CHANNEL = 16  # onions_in_pot: the channels a cell's contents set
