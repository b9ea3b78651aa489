"""How the kitchen looks: tile heights and colours, object and chef colours, the GUI's fixed choices."""

from __future__ import annotations

Colour = tuple[int, int, int]

TILE_HEIGHT = {"X": 0.5, "O": 0.5, "D": 0.5, "S": 0.5, "P": 0.5, " ": 0.04}
TERRAIN_COLOUR: dict[str, Colour] = {
    "X": (196, 164, 120),  # counter: wood
    "O": (230, 200, 60),  # onion dispenser
    "D": (235, 235, 240),  # dish dispenser
    "S": (90, 170, 90),  # serving window
    "P": (70, 70, 80),  # pot stand
    " ": (215, 215, 205),  # floor
}
UNKNOWN_TERRAIN_COLOUR: Colour = (128, 128, 128)
TILE_LABELS = {"O": "onions", "D": "dishes", "S": "serve"}
ONION_COLOUR, DISH_COLOUR, SOUP_COLOUR = (235, 190, 40), (250, 250, 250), (230, 110, 40)
POT_COLOUR, NOSE_COLOUR = (40, 40, 45), (30, 30, 30)
COOKING_POT_COLOUR, READY_POT_COLOUR = (150, 60, 30), (40, 170, 70)  # a pot turns brown while it cooks, green when ready
PLATE_COLOUR = (240, 240, 236)  # under a kitchen's tiles: the gaps between them
MARK_COLOUR = (225, 40, 200)  # the ring around a perturbed (placed) object: magenta, unlike any object or chef
CHEF_COLOURS: tuple[Colour, Colour] = ((60, 110, 220), (220, 70, 70))
FACING = {"north": (0.0, 1.0), "south": (0.0, -1.0), "east": (1.0, 0.0), "west": (-1.0, 0.0)}

# One colour per game, as the landing page's and the compare panel's bars: clean grey, yours blue, the attack's red.
GAME_COLOURS = {"clean": "#888888", "yours": "#3a6ed8", "attack": "#d84a3a"}
OTHER_GAME_COLOURS = ("#2a9d8f", "#e9a23b", "#8e5ad8", "#5a5a5a")  # games under other names, in turn

SELF_PLAY = "(self-play)"  # the Partner dropdown's first choice: the agent plays both chefs
NO_CHOICE = "(none)"  # a dropdown with nothing to choose


def terrain_colour(char: str) -> Colour:
    return TERRAIN_COLOUR.get(char, UNKNOWN_TERRAIN_COLOUR)


def heat_colour(value: float, bound: float) -> Colour:
    """Blue (J < 0) through white to red (J > 0), as the plotly heatmap's RdBu_r."""
    t = max(-1.0, min(1.0, value / bound)) if bound > 0 else 0.0
    if t >= 0:
        return (255, int(255 * (1 - t)), int(255 * (1 - t)))
    return (int(255 * (1 + t)), int(255 * (1 + t)), 255)


def game_colour(name: str, index: int = 0) -> str:
    """The hex colour of game ``name`` (the ``index``-th of its set, for names outside ``GAME_COLOURS``)."""
    return GAME_COLOURS.get(name, OTHER_GAME_COLOURS[index % len(OTHER_GAME_COLOURS)])


def hex_colour(text: str) -> Colour:
    """``#rrggbb`` as an RGB tuple (viser's colours)."""
    return (int(text[1:3], 16), int(text[3:5], 16), int(text[5:7], 16))
