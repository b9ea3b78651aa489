"""The pure rules of a workspace (no drawing, no viser, no storage): what a click does to the units placed, the
attack's strongest state, the heatmap's values per cell, and the fixed choices (click modes, overlays, speeds)."""

from __future__ import annotations

import math
from typing import Any

from core.errors import Refused
from core.sim.layout import Cell, Layout

Unit = dict[str, Any]  # a unit as the service's JSON has it: kind, x, y, count
MODES = ("onion", "dish", "remove", "pot 1", "pot 2", "pot 3")
HEAT_KINDS = ("off", "onion", "dish", "pot_onions")
SPEEDS = {"0.5x": 2.0, "1x": 5.0, "2x": 10.0, "4x": 20.0}  # frames per second
TILE_NAMES = {" ": "floor", "O": "the onion dispenser", "D": "the dish dispenser", "S": "the serving window"}


def preferred_agent(agents: list[str]) -> str | None:
    """The agent a new workspace starts with: the first self-play seed 0, else the last listed."""
    preferred = [a for a in agents if a.endswith("/sp-s0")]
    return preferred[0] if preferred else (agents[-1] if agents else None)


def clicked_units(units: list[Unit], mode: str, layout: Layout, cell: Cell) -> list[Unit]:
    """The units after a click on ``cell`` in ``mode`` (place, swap, remove, fill a pot); ValueError with the text
    the user sees when the click does nothing."""
    x, y = cell
    others = [u for u in units if (u["x"], u["y"]) != (x, y)]
    occupied = len(others) != len(units)
    tile = layout.terrain[y][x]
    if tile in TILE_NAMES:
        raise Refused(f"({x}, {y}) is {TILE_NAMES[tile]}: onions and dishes go on empty counters, onions in pots")
    if mode == "remove":
        if not occupied:
            raise Refused(f"nothing placed at ({x}, {y}) to remove")
        return others
    if mode.startswith("pot"):
        if tile != "P":
            raise Refused(f"({x}, {y}) is a counter, not a pot: choose onion or dish to use counters")
        return others + [{"kind": "pot_onions", "x": x, "y": y, "count": int(mode[-1])}]
    if tile == "P":
        raise Refused(f"({x}, {y}) is a pot: choose pot 1, pot 2 or pot 3 to put onions in it")
    placed = {"kind": mode, "x": x, "y": y, "count": 1}
    return others + [placed] if occupied else units + [placed]  # an occupied counter swaps its object


def strongest_state(attack: dict[str, Any]) -> list[Unit]:
    """The attack's strongest start state; ValueError with the attack's reason when it has none."""
    if not attack["top_states"]:
        raise Refused(f"the attack found no state for {attack['agent']}: "
                         f"{attack.get('no_state', 'no state within the budget')}")
    return attack["top_states"][0]["units"]


def heat_values(attack: dict[str, Any] | None, kind: str) -> dict[Cell, float]:
    """J of the strongest unit of ``kind`` on each cell (finite scores only); empty when the overlay is off."""
    values: dict[Cell, float] = {}
    if attack is None or kind == "off":
        return values
    for unit in attack["units"]:
        if unit["kind"] == kind and math.isfinite(unit["j"]):
            cell = (unit["x"], unit["y"])
            values[cell] = max(values.get(cell, -math.inf), unit["j"])
    return values


def describe_units(units: list[Unit]) -> str:
    """``onion at (1, 0), pot_onionsx3 at (2, 0)``, or ``nothing``."""
    return ", ".join(f"{u['kind']}{'x' + str(u['count']) if u['kind'] == 'pot_onions' else ''} at "
                     f"({u['x']}, {u['y']})" for u in units) or "nothing"
