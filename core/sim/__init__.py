"""The batched Overcooked simulator (overcooked_ai's game with ``old_dynamics=True``), in torch."""

from core.sim.constants import (
    COOK_TIME,
    DELIVERY_REWARD,
    DISH_PICKUP_REWARD,
    PLACEMENT_IN_POT_REW,
    SOUP_PICKUP_REWARD,
    Action,
    Direction,
    Obj,
)
from core.sim.dynamics import step
from core.sim.encoding import CHANNEL, CHANNEL_NAMES, NUM_CHANNELS, encode
from core.sim.env import OvercookedEnv, OvercookedVectorEnv
from core.sim.interop import state_from_dicts, state_to_dicts
from core.sim.layout import Layout, Terrain
from core.sim.layouts import LAYOUT_NAMES, PAPER_LAYOUTS, layout_names, load_layout
from core.sim.pettingzoo_env import OvercookedParallelEnv
from core.sim.state import State, initial_state

__all__ = [
    "CHANNEL",
    "CHANNEL_NAMES",
    "COOK_TIME",
    "DELIVERY_REWARD",
    "DISH_PICKUP_REWARD",
    "LAYOUT_NAMES",
    "NUM_CHANNELS",
    "PAPER_LAYOUTS",
    "PLACEMENT_IN_POT_REW",
    "SOUP_PICKUP_REWARD",
    "Action",
    "Direction",
    "Layout",
    "Obj",
    "OvercookedEnv",
    "OvercookedParallelEnv",
    "OvercookedVectorEnv",
    "State",
    "Terrain",
    "encode",
    "initial_state",
    "layout_names",
    "load_layout",
    "state_from_dicts",
    "state_to_dicts",
    "step",
]
