"""The workspace: what the user has chosen and what the scene shows (no drawing, no viser), and the pure rules for
what a click or an attack does to it.

One ``Workspace`` per server today (every browser tab sees the same kitchen); all of it lives in this one object so
that one per viewer is a matter of keeping one per client.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from core.errors import Refused
from core.sim.layout import Cell, Layout

Unit = dict[str, Any]  # a unit as the service's JSON has it: kind, x, y, count


@dataclass
class Workspace:
    """The shared kitchen: layout, agent and partner, the stored scenario, click mode, overlay, replay and job."""

    layout: Layout
    scenario_id: int
    agent_id: str | None = None
    partner_id: str | None = None
    """None: comparisons in self-play; else cross-play with this agent."""
    mode: str = "onion"
    heat_kind: str = "off"
    attack: dict[str, Any] | None = None
    comparison: dict[str, dict[str, Any]] = field(default_factory=dict)
    replay_frames: list[dict[str, Any]] = field(default_factory=list)
    replay_t: int = 0
    playing: bool = False
    speed: str = "1x"
    job_id: int | None = None
    message: str = ""

    @property
    def layout_name(self) -> str:
        return self.layout.name

    def change_layout(self, layout: Layout, scenario_id: int, agent_id: str | None) -> None:
        """A fresh kitchen on ``layout`` with its own scenario and agent: the old kitchen's partner, attack,
        comparison, replay and overlay are dropped; the click mode, replay speed and BAT job are kept."""
        self.layout, self.scenario_id, self.agent_id, self.partner_id = layout, scenario_id, agent_id, None
        self.attack, self.comparison, self.heat_kind = None, {}, "off"
        self.replay_frames, self.replay_t, self.playing = [], 0, False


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
    if mode == "remove":
        if not occupied:
            raise Refused(f"nothing placed at ({x}, {y}) to remove")
        return others
    if mode.startswith("pot"):
        if layout.terrain[y][x] != "P":
            raise Refused(f"refused: ({x}, {y}) is not a pot; choose onion or dish to use counters")
        return others + [{"kind": "pot_onions", "x": x, "y": y, "count": int(mode[-1])}]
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
