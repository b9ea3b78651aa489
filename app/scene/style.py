"""How the kitchen looks in 3D: tile heights, the colours (kept in core.sim.palette, which the 2D drawings share),
the GUI's fixed choices."""

from __future__ import annotations

from core.sim.palette import (  # noqa: F401 (the scene's modules import the colours from here)
    CHEF_COLOURS,
    DISH_COLOUR,
    NOSE_COLOUR,
    ONION_COLOUR,
    POT_COLOUR,
    SOUP_COLOUR,
    TERRAIN_COLOUR,
    TILE_LABELS,
    UNKNOWN_TERRAIN_COLOUR,
    Colour,
    heat_colour,
    terrain_colour,
)

TILE_HEIGHT = {"X": 0.5, "O": 0.5, "D": 0.5, "S": 0.5, "P": 0.5, " ": 0.04}
FACING = {"north": (0.0, 1.0), "south": (0.0, -1.0), "east": (1.0, 0.0), "west": (-1.0, 0.0)}

MODES = ("onion", "dish", "remove", "pot 1", "pot 2", "pot 3")
HEAT_KINDS = ("off", "onion", "dish", "pot_onions")
SPEEDS = {"0.5x": 2.0, "1x": 5.0, "2x": 10.0, "4x": 20.0}  # frames per second
SELF_PLAY = "(self-play)"  # the Partner dropdown's first choice: the agent plays both chefs
NO_CHOICE = "(none)"  # a dropdown with nothing to choose

