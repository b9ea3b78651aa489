"""A 2D picture of one frame (``core.sim.render.frame_json``'s shape), seen from above in the 3D scene's colours:
tiles, objects on counters, pots with their onions and timer, chefs with a nose where they face and what they hold.
Videos, the failure card's kitchen and its heatmap are all drawn by ``draw_frame``.

Text is drawn without anti-aliasing and shapes with flat colours, so a frame has few distinct colours and a GIF keeps
it pixel for pixel (GIF stores at most 256 colours per frame).
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Mapping
from typing import Any

from PIL import Image, ImageDraw, ImageFont

from core.sim.palette import (
    CHEF_COLOURS,
    DISH_COLOUR,
    MARK_COLOUR,
    NOSE_COLOUR,
    ONION_COLOUR,
    POT_COLOUR,
    SOUP_COLOUR,
    TILE_LABELS,
    Colour,
    heat_colour,
    terrain_colour,
)

Cell = tuple[int, int]
GAP_COLOUR: Colour = (120, 120, 112)  # between tiles, as the 3D boxes' gaps
HUD_BACKGROUND, HUD_TEXT = (35, 35, 40), (250, 250, 250)
LABEL_TEXT, POT_TEXT, DISH_RIM = (50, 45, 40), (255, 255, 255), (150, 150, 155)
LEGEND_BACKGROUND, LEGEND_TEXT = (250, 250, 250), (30, 30, 30)
HEAT_LEGEND = "red = stronger attack, blue = weaker; J of the strongest unit on each cell"
FACING = {"north": (0, -1), "south": (0, 1), "east": (1, 0), "west": (-1, 0)}  # image axes: y grows down
LEGEND_STEPS = 64


@functools.lru_cache(maxsize=16)
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


def _circle(draw: ImageDraw.ImageDraw, centre: tuple[float, float], radius: float, fill: Colour,
            outline: Colour | None = None) -> None:
    x, y = centre
    draw.ellipse((x - radius, y - radius, x + radius, y + radius), fill=fill, outline=outline)


def _centre(cell: Cell, cell_px: int) -> tuple[float, float]:
    return (cell[0] + 0.5) * cell_px, (cell[1] + 0.5) * cell_px


def _object(draw: ImageDraw.ImageDraw, what: str | None, centre: tuple[float, float], cell_px: int,
            scale: float = 1.0) -> None:
    """An onion (yellow ball), a dish (white plate) or a soup (orange in a plate)."""
    if what == "onion":
        _circle(draw, centre, 0.18 * cell_px * scale, ONION_COLOUR, outline=(160, 120, 20))
    elif what in ("dish", "soup"):
        _circle(draw, centre, 0.24 * cell_px * scale, DISH_COLOUR, outline=DISH_RIM)
        if what == "soup":
            _circle(draw, centre, 0.16 * cell_px * scale, SOUP_COLOUR)


@functools.lru_cache(maxsize=256)
def wrap_text(text: str, size: int, width: int) -> tuple[str, ...]:
    """``text`` broken at spaces into lines no wider than ``width`` pixels in the font of ``size`` (a longer word
    stays whole); a newline in ``text`` always breaks. Cached: a video's heads-up lines repeat."""
    font, lines = _font(size), []
    for paragraph in text.split("\n"):
        line = ""
        for word in paragraph.split(" "):
            candidate = f"{line} {word}" if line else word
            if line and font.getlength(candidate) > width:
                lines.append(line)
                line = word
            else:
                line = candidate
        lines.append(line)
    return tuple(lines)


def _line_px(size: int) -> int:
    """The height of a line of text in the font of ``size``, descenders included."""
    return int(size * 1.3) + 1


@functools.lru_cache(maxsize=256)
def _text_line(line: str, size: int, width: int, background: Colour, colour: Colour) -> Image.Image:
    image = Image.new("RGB", (width, _line_px(size)), background)
    draw = ImageDraw.Draw(image)
    draw.fontmode = "1"
    draw.text((5, 0), line, fill=colour, font=_font(size))
    return image


def _text_strip(text: str, size: int, width: int, background: Colour, colour: Colour) -> Image.Image:
    """``text`` wrapped to ``width`` on a ``background`` strip."""
    lines = wrap_text(text, size, width - 10)
    strip = Image.new("RGB", (width, len(lines) * _line_px(size) + 6), background)
    for i, line in enumerate(lines):
        strip.paste(_text_line(line, size, width, background, colour), (0, 3 + i * _line_px(size)))
    return strip


@functools.lru_cache(maxsize=32)
def _background(terrain: tuple[str, ...], cell_px: int, heat: tuple[tuple[Cell, float], ...]) -> Image.Image:
    """The tiles (heat-painted where ``heat`` has a value) and their labels: the same in every frame of a game, so
    drawn once and copied."""
    values = dict(heat)
    bound = max((abs(v) for v in values.values()), default=0.0)
    font = _font(max(8, cell_px // 4))
    image = Image.new("RGB", (len(terrain[0]) * cell_px, len(terrain) * cell_px), GAP_COLOUR)
    draw = ImageDraw.Draw(image)
    draw.fontmode = "1"
    for y, row in enumerate(terrain):
        for x, char in enumerate(row):
            colour = heat_colour(values[(x, y)], bound) if (x, y) in values else terrain_colour(char)
            draw.rectangle((x * cell_px + 1, y * cell_px + 1, (x + 1) * cell_px - 2, (y + 1) * cell_px - 2),
                           fill=colour)
            if char in TILE_LABELS:
                draw.text(_centre((x, y), cell_px), TILE_LABELS[char], fill=LABEL_TEXT, font=font, anchor="mm")
    return image


def _pots(draw: ImageDraw.ImageDraw, frame: Mapping[str, Any], cell_px: int) -> None:
    """Each pot, its onions (orange once cooking) and its timer (``12 left``) or ``ready``."""
    font = _font(max(8, cell_px // 4))
    for pot in frame["pots"]:
        cx, cy = _centre((pot["x"], pot["y"]), cell_px)
        _circle(draw, (cx, cy), 0.34 * cell_px, POT_COLOUR)
        colour = SOUP_COLOUR if pot["cooking_tick"] >= 0 else ONION_COLOUR
        for i in range(pot["onions"]):
            _circle(draw, (cx + (i - 1) * 0.2 * cell_px, cy + 0.06 * cell_px), 0.09 * cell_px, colour)
        text = "ready" if pot["ready"] else (f"{pot['cook_time_remaining']} left"
                                             if pot["cook_time_remaining"] is not None else "")
        if text:
            draw.text((cx, cy - 0.2 * cell_px), text, fill=POT_TEXT, font=font, anchor="mm")


def _chefs(draw: ImageDraw.ImageDraw, frame: Mapping[str, Any], cell_px: int) -> None:
    """Each chef: a disc in its colour, a dark nose on the side it faces, its number behind and what it holds."""
    font = _font(max(8, cell_px // 4))
    for chef in frame["chefs"]:
        cx, cy = _centre((chef["x"], chef["y"]), cell_px)
        dx, dy = FACING[chef["orientation"]]
        _circle(draw, (cx, cy), 0.3 * cell_px, CHEF_COLOURS[chef["index"]])
        draw.text((cx - 0.15 * cell_px * dx, cy - 0.15 * cell_px * dy), str(chef["index"] + 1), fill=POT_TEXT,
                  font=font, anchor="mm")
        _object(draw, chef["held"], (cx + 0.12 * cell_px * dx, cy + 0.12 * cell_px * dy), cell_px, scale=0.75)
        nose = 0.08 * cell_px  # drawn last: where a chef faces stays visible whatever it holds
        nx, ny = cx + 0.3 * cell_px * dx, cy + 0.3 * cell_px * dy
        draw.rectangle((nx - nose, ny - nose, nx + nose, ny + nose), fill=NOSE_COLOUR)


def _legend(width: int, heat: Mapping[Cell, float], cell_px: int) -> Image.Image:
    """The heat scale: a blue-white-red bar from -max|J| to +max|J| and what red means."""
    bound = max((abs(v) for v in heat.values()), default=0.0)
    text = _text_strip(f"{HEAT_LEGEND} (|J| up to {bound:.3g})", max(10, cell_px // 4), width, LEGEND_BACKGROUND,
                       LEGEND_TEXT)
    bar_px = max(10, cell_px // 4)
    legend = Image.new("RGB", (width, text.height + bar_px + 4), LEGEND_BACKGROUND)
    draw = ImageDraw.Draw(legend)
    step = (width - 10) / LEGEND_STEPS
    for i in range(LEGEND_STEPS):
        value = -bound + 2 * bound * (i + 0.5) / LEGEND_STEPS
        draw.rectangle((5 + i * step, 2, 5 + (i + 1) * step, 2 + bar_px), fill=heat_colour(value, bound))
    legend.paste(text, (0, bar_px + 4))
    return legend


def draw_frame(frame: Mapping[str, Any], *, cell_px: int = 48, marked: Iterable[Cell] = (),
               heat: Mapping[Cell, float] | None = None, hud: str | None = None) -> Image.Image:
    """The kitchen of ``frame`` as an RGB image, ``cell_px`` pixels per cell.

    Args:
        marked: cells outlined in magenta (where the unit perturbations were placed).
        heat: a value per cell painted over its tile, blue (< 0) to red (> 0), with a legend below the kitchen.
        hud: a heads-up line above the kitchen (wrapped to its width; a newline starts a new line).
    """
    if cell_px < 16:
        raise ValueError(f"cell_px must be at least 16, got {cell_px}")
    width = frame["width"] * cell_px
    kitchen = _background(tuple(frame["terrain"]), cell_px, tuple(sorted((heat or {}).items()))).copy()
    draw = ImageDraw.Draw(kitchen)
    draw.fontmode = "1"
    for cell in marked:
        inset = 2
        draw.rectangle((cell[0] * cell_px + inset, cell[1] * cell_px + inset, (cell[0] + 1) * cell_px - inset - 1,
                        (cell[1] + 1) * cell_px - inset - 1), outline=MARK_COLOUR, width=max(2, cell_px // 14))
    for counter in frame["counters"]:
        _object(draw, counter["object"], _centre((counter["x"], counter["y"]), cell_px), cell_px)
    _pots(draw, frame, cell_px)
    _chefs(draw, frame, cell_px)
    parts = [kitchen]
    if hud is not None:
        parts.insert(0, _text_strip(hud, max(11, cell_px * 2 // 7), width, HUD_BACKGROUND, HUD_TEXT))
    if heat:
        parts.append(_legend(width, heat, cell_px))
    if len(parts) == 1:
        return kitchen
    image = Image.new("RGB", (width, sum(p.height for p in parts)), LEGEND_BACKGROUND)
    top = 0
    for part in parts:
        image.paste(part, (0, top))
        top += part.height
    return image
