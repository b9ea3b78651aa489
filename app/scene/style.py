"""How the kitchen looks in 3D: tile heights, the colours (kept in core.sim.palette, which the 2D drawings share),
the GUI's fixed choices."""

from __future__ import annotations

from core.sim.palette import (  # noqa: F401 (the scene's modules import the colours from here)
    CHEF_COLOURS,
    COOKING_POT_COLOUR,
    DISH_COLOUR,
    HEAT_SCALE,
    MARK_COLOUR,
    NOSE_COLOUR,
    ONION_COLOUR,
    PLATE_COLOUR,
    POT_COLOUR,
    READY_POT_COLOUR,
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

# One colour per game, as the landing page's and the compare panel's bars: clean grey, yours blue, the attack's red.
GAME_COLOURS = {"clean": "#888888", "yours": "#3a6ed8", "attack": "#d84a3a"}
OTHER_GAME_COLOURS = ("#2a9d8f", "#e9a23b", "#8e5ad8", "#5a5a5a")  # games under other names, in turn

SELF_PLAY = "(self-play)"  # the Partner dropdown's first choice: the agent plays both chefs
NO_CHOICE = "(none)"  # a dropdown with nothing to choose


def game_colour(name: str, index: int = 0) -> str:
    """The hex colour of game ``name`` (the ``index``-th of its set, for names outside ``GAME_COLOURS``)."""
    return GAME_COLOURS.get(name, OTHER_GAME_COLOURS[index % len(OTHER_GAME_COLOURS)])


def hex_colour(text: str) -> Colour:
    """``#rrggbb`` as an RGB tuple (viser's colours)."""
    return (int(text[1:3], 16), int(text[3:5], 16), int(text[5:7], 16))
