"""The pure rules of a workspace (no drawing, no viser, no storage): what a click does to the units placed, the
attack's strongest state, the heatmap's values per cell (J, J_exact or the true drop) and how well they agree, and
the fixed choices (click modes, overlays, overlay values, speeds)."""

from __future__ import annotations

import math
from typing import Any

from core.attack.ground_truth import rank_agreement
from core.attack.report import HEAT_VALUES as VALUE_FIELDS
from core.errors import Refused
from core.sim.layout import Cell, Layout

Unit = dict[str, Any]  # a unit as the service's JSON has it: kind, x, y, count
MODES = ("onion", "dish", "remove", "pot 1", "pot 2", "pot 3")
HEAT_KINDS = ("off", "onion", "dish", "pot_onions")
HEAT_VALUES = tuple(VALUE_FIELDS)
"""What the heatmap colours: the first-order score J, the exact objective J_exact, or the measured true drop (each
unit's field in the attack's JSON: ``VALUE_FIELDS``; the true drop merged in by ``with_true_drops``)."""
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


def heat_values(attack: dict[str, Any] | None, kind: str, value: str = "J") -> dict[Cell, float]:
    """``value`` (J, J_exact or true drop) of the strongest unit of ``kind`` on each cell (known, finite values
    only); empty when the overlay is off."""
    values: dict[Cell, float] = {}
    if attack is None or kind == "off":
        return values
    name = VALUE_FIELDS[value]
    for unit in attack["units"]:
        number = unit.get(name)
        if unit["kind"] == kind and number is not None and math.isfinite(number):
            cell = (unit["x"], unit["y"])
            values[cell] = max(values.get(cell, -math.inf), number)
    return values


def has_value(attack: dict[str, Any] | None, value: str) -> bool:
    """Whether every unit of the attack has ``value`` (J_exact is computed on request, the true drop merged in)."""
    return attack is not None and bool(attack["units"]) and all(
        u.get(VALUE_FIELDS[value]) is not None for u in attack["units"])


def with_true_drops(attack: dict[str, Any], drops: dict[str, Any] | None) -> dict[str, Any]:
    """The attack with each unit's true drop and its s.e. from ``drops`` (the service's true drops of the same
    start; None: the attack as it is)."""
    if drops is None:
        return attack
    measured = {(u["kind"], u["x"], u["y"], u["count"]): u for u in drops["units"]}
    units = []
    for unit in attack["units"]:
        found = measured.get((unit["kind"], unit["x"], unit["y"], unit["count"]))
        units.append(unit if found is None else {**unit, "true_drop": found["true_drop"],
                                                 "true_drop_se": found["true_drop_se"]})
    return {**attack, "units": units}


def value_agreement(attack: dict[str, Any] | None) -> dict[str, float | None]:
    """Spearman between J, J_exact and the true drop over every unit (None where a value is not known yet)."""
    if attack is None:
        return {}
    return rank_agreement({value: [u.get(VALUE_FIELDS[value]) for u in attack["units"]] for value in HEAT_VALUES})


def describe_units(units: list[Unit]) -> str:
    """``onion at (1, 0), pot_onionsx3 at (2, 0)``, or ``nothing``."""
    return ", ".join(f"{u['kind']}{'x' + str(u['count']) if u['kind'] == 'pot_onions' else ''} at "
                     f"({u['x']}, {u['y']})" for u in units) or "nothing"
