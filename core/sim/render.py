"""Text rendering of a game (ASCII, with held objects and pot contents) and a JSON frame for the web front end."""

from __future__ import annotations

from typing import Any

from core.sim.constants import COOK_TIME, OBJECT_NAMES, Direction, Obj
from core.sim.layout import Layout, Terrain
from core.sim.state import State

ORIENTATION_ARROWS = {Direction.NORTH: "^", Direction.SOUTH: "v", Direction.EAST: ">", Direction.WEST: "<"}
OBJECT_LETTERS = {Obj.EMPTY: " ", Obj.ONION: "o", Obj.DISH: "d", Obj.SOUP: "s"}
CELL_WIDTH = 5
LEGEND = (
    "legend: X counter, O onion dispenser, D dish dispenser, S serving, P pot (P2 = 2 onions idle, "
    "P~7 = cooking with 7 steps left, P! = ready); chefs 1/2 with facing ^v<> and held o=onion d=dish s=soup"
)


def _pot_text(onions: int, tick: int) -> str:
    if onions == 0:
        return "P"
    if tick < 0:
        return f"P{onions}"
    if tick >= COOK_TIME:
        return "P!"
    return f"P~{COOK_TIME - tick}"


def render_text(layout: Layout, state: State, index: int = 0, *, legend: bool = False) -> str:
    """ASCII picture of game ``index`` of ``state``, one fixed-width cell per grid cell, plus a status line."""
    game = state.index(index).to("cpu")
    chefs = {int(game.pos[0, c]): c for c in range(2)}
    lines = []
    for y in range(layout.height):
        cells = []
        for x in range(layout.width):
            cell = layout.cell_index((x, y))
            if cell in chefs:
                chef = chefs[cell]
                text = f"{chef + 1}{ORIENTATION_ARROWS[Direction(int(game.ori[0, chef]))]}"
                text += OBJECT_LETTERS[Obj(int(game.held[0, chef]))].strip()
            else:
                terrain = layout.terrain_at((x, y))
                if terrain == Terrain.POT:
                    text = _pot_text(int(game.pot_onions[0, cell]), int(game.pot_tick[0, cell]))
                elif terrain == Terrain.FLOOR:
                    text = "."
                else:
                    text = layout.symbol_at((x, y)) + OBJECT_LETTERS[Obj(int(game.objects[0, cell]))].strip()
            cells.append(text.ljust(CELL_WIDTH))
        lines.append("".join(cells).rstrip())
    held = ", ".join(
        f"chef {c + 1} holds {OBJECT_NAMES.get(Obj(int(game.held[0, c])), 'nothing')}" for c in range(2)
    )
    lines.append(f"t={int(game.timestep[0])}  {held}")
    if legend:
        lines.append(LEGEND)
    return "\n".join(lines)


def frame_json(layout: Layout, state: State, index: int = 0) -> dict[str, Any]:
    """A JSON-serialisable description of game ``index``: terrain, chefs, objects on counters and pots."""
    game = state.index(index).to("cpu")
    chefs = []
    for c in range(2):
        x, y = layout.cell_at(int(game.pos[0, c]))
        held = Obj(int(game.held[0, c]))
        chefs.append(
            {
                "index": c,
                "x": x,
                "y": y,
                "orientation": Direction(int(game.ori[0, c])).name.lower(),
                "held": OBJECT_NAMES.get(held),
            }
        )
    counters = []
    for cell in layout.counters:
        code = Obj(int(game.objects[0, layout.cell_index(cell)]))
        if code != Obj.EMPTY:
            counters.append({"x": cell[0], "y": cell[1], "object": OBJECT_NAMES[code]})
    pots = []
    for cell in layout.pots:
        i = layout.cell_index(cell)
        onions, tick = int(game.pot_onions[0, i]), int(game.pot_tick[0, i])
        cooking_started = onions > 0 and tick >= 0
        pots.append(
            {
                "x": cell[0],
                "y": cell[1],
                "onions": onions,
                "cooking_tick": tick if onions > 0 else -1,
                "cook_time_remaining": max(COOK_TIME - tick, 0) if cooking_started else None,
                "ready": cooking_started and tick >= COOK_TIME,
            }
        )
    return {
        "layout": layout.name,
        "width": layout.width,
        "height": layout.height,
        "terrain": list(layout.terrain),
        "timestep": int(game.timestep[0]),
        "chefs": chefs,
        "counters": counters,
        "pots": pots,
    }
