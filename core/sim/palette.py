"""The kitchen's colours, in one place: the 3D scene (app/scene) and the 2D drawings of videos and cards
(core.sim.draw) both read them, so a game looks the same wherever it is shown."""

from __future__ import annotations

import plotly.colors

Colour = tuple[int, int, int]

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
CHEF_COLOURS: tuple[Colour, Colour] = ((60, 110, 220), (220, 70, 70))
MARK_COLOUR: Colour = (225, 40, 200)
"""The ring (3D) or outline (2D) of a cell where a unit perturbation was placed (magenta: no tile, object or heat
colour is)."""
COOKING_POT_COLOUR, READY_POT_COLOUR = (150, 60, 30), (40, 170, 70)  # a pot turns brown while it cooks, green when ready
PLATE_COLOUR: Colour = (240, 240, 236)  # under a kitchen's tiles: the gaps between them


def terrain_colour(char: str) -> Colour:
    return TERRAIN_COLOUR.get(char, UNKNOWN_TERRAIN_COLOUR)


def _rgb(text: str) -> Colour:
    red, green, blue = (int(v) for v in text.removeprefix("rgb(").removesuffix(")").split(","))
    return red, green, blue


HEAT_SCALE: tuple[Colour, ...] = tuple(_rgb(c) for c in plotly.colors.sequential.RdBu_r)  # blue, white, red


def heat_colour(value: float, bound: float) -> Colour:
    """J's colour on plotly's RdBu_r over [-bound, bound] (blue J < 0, white 0, red J > 0), interpolated between its
    stops as a plotly heatmap does: the overlay on the kitchen and the 2D drawings match the heatmap beside them."""
    t = max(-1.0, min(1.0, value / bound)) if bound > 0 else 0.0
    position = (t + 1) / 2 * (len(HEAT_SCALE) - 1)
    low = min(int(position), len(HEAT_SCALE) - 2)
    weight = position - low
    return tuple(round(a + (b - a) * weight) for a, b in zip(HEAT_SCALE[low], HEAT_SCALE[low + 1], strict=True))
