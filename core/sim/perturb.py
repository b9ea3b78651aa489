"""The paper's threat model: unit perturbations of a start state, their validation, application and distance.

A unit perturbation (Wang & Liu, "Testing environment") is one of: put an onion on a reachable empty counter, put a
dish on a reachable empty counter, put 1-3 onions in an empty pot. The distance D(s, s') between a start state and a
perturbed one is the minimal number of units turning s into s'. A counter (or pot) is reachable when a chef can stand
next to it starting from its start cell.

batlab's choice where the paper is silent: 3 onions put in a pot form a soup that has just begun cooking (cooking tick
0, 20 steps left), as overcooked_ai's old dynamics do the moment a pot holds 3 onions; 1 or 2 onions stay idle.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import torch

from core.errors import Refused
from core.sim.constants import IDLE_TICK, ONIONS_PER_SOUP, Obj
from core.sim.layout import Layout, Terrain
from core.sim.state import State, initial_state

UnitKind = Literal["onion", "dish", "pot_onions"]
UNIT_KINDS: tuple[str, ...] = ("onion", "dish", "pot_onions")
COUNTER_UNIT_OBJECT = {"onion": Obj.ONION, "dish": Obj.DISH}
THREE_ONION_START_TICK = 0  # a 3-onion pot starts as a soup that has just begun cooking
_UNIT_KEYS = frozenset({"kind", "x", "y", "count"})


@dataclass(frozen=True, order=True)
class UnitPerturbation:
    """One unit perturbation. ``count`` is the number of onions for ``pot_onions`` and 1 otherwise."""

    kind: UnitKind
    x: int
    y: int
    count: int = 1

    @property
    def cell(self) -> tuple[int, int]:
        return (self.x, self.y)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "x": self.x, "y": self.y, "count": self.count}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> UnitPerturbation:
        """Parse ``{"kind": ..., "x": ..., "y": ..., "count": ...}`` (count optional for onion/dish)."""
        if not isinstance(data, Mapping):
            raise Refused(f"a unit perturbation must be an object, got {data!r}")
        unknown = set(data) - _UNIT_KEYS
        if unknown:
            raise Refused(f"unit perturbation {dict(data)}: unknown keys {sorted(unknown)}")
        for key in ("kind", "x", "y"):
            if key not in data:
                raise Refused(f"unit perturbation {dict(data)}: missing {key!r}")
        kind = data["kind"]
        if kind not in UNIT_KINDS:
            raise Refused(f"unit perturbation {dict(data)}: kind must be one of {list(UNIT_KINDS)}, got {kind!r}")
        values = {}
        for key in ("x", "y", "count"):
            value = data.get(key, 1)
            if isinstance(value, bool) or not isinstance(value, int):
                raise Refused(f"unit perturbation {dict(data)}: {key} must be an integer, got {value!r}")
            values[key] = value
        unit = cls(kind=kind, x=values["x"], y=values["y"], count=values["count"])
        unit._check_count()
        return unit

    def _check_count(self) -> None:
        if self.kind == "pot_onions":
            if not 1 <= self.count <= ONIONS_PER_SOUP:
                raise Refused(f"{self}: a pot takes 1 to {ONIONS_PER_SOUP} onions, got count {self.count}")
        elif self.count != 1:
            raise Refused(f"{self}: count must be 1 for an {self.kind} on a counter, got {self.count}")

    def __str__(self) -> str:
        if self.kind == "pot_onions":
            return f"{self.count} onion(s) in the pot at ({self.x}, {self.y})"
        return f"{self.kind} on the counter at ({self.x}, {self.y})"


def units_to_json(units: Iterable[UnitPerturbation]) -> str:
    return json.dumps([u.to_dict() for u in units])


def units_from_json(data: str | Sequence[Mapping[str, Any]]) -> list[UnitPerturbation]:
    """Units from a JSON string or an already parsed list of dicts."""
    if isinstance(data, str):
        try:
            data = json.loads(data)
        except json.JSONDecodeError as error:
            raise Refused(f"perturbation JSON is not valid JSON: {error}") from error
    if isinstance(data, Mapping) and "units" in data:
        data = data["units"]
    if not isinstance(data, list):
        raise Refused(f"perturbations must be a JSON list of unit objects, got {type(data).__name__}")
    return [UnitPerturbation.from_dict(item) for item in data]


def _single(state: State | None, layout: Layout) -> State:
    if state is None:
        return initial_state(layout)
    return state


def enumerate_unit_perturbations(layout: Layout, state: State | None = None) -> list[UnitPerturbation]:
    """Every unit perturbation feasible in ``state`` (default: the standard start state; one game).

    Order: counters in row-major order (onion, then dish), then pots in row-major order (1, 2, 3 onions).
    """
    state = _single(state, layout)
    if state.batch_size != 1:
        raise Refused(f"enumerate_unit_perturbations takes a single game, got a batch of {state.batch_size}")
    objects = state.objects[0].cpu()
    pot_onions = state.pot_onions[0].cpu()
    units: list[UnitPerturbation] = []
    for cell in layout.reachable_counters:
        if objects[layout.cell_index(cell)] == Obj.EMPTY:
            units.extend(UnitPerturbation(kind, *cell) for kind in ("onion", "dish"))  # type: ignore[arg-type]
    for cell in layout.reachable_pots:
        if pot_onions[layout.cell_index(cell)] == 0:
            units.extend(UnitPerturbation("pot_onions", *cell, count) for count in range(1, ONIONS_PER_SOUP + 1))
    return units


def validate_perturbations(layout: Layout, state: State, units: Sequence[UnitPerturbation]) -> None:
    """Raise ``ValueError`` naming the first unit that cannot be applied to every game of ``state``."""
    seen: dict[tuple[int, int], UnitPerturbation] = {}
    objects = state.objects.cpu()
    pot_onions = state.pot_onions.cpu()
    reachable_counters = set(layout.reachable_counters)
    reachable_pots = set(layout.reachable_pots)
    for unit in units:
        if not isinstance(unit, UnitPerturbation):
            raise Refused(f"expected UnitPerturbation objects, got {unit!r}")
        unit._check_count()
        if not layout.in_bounds(unit.cell):
            raise Refused(f"{unit}: cell is off the {layout.width}x{layout.height} grid of {layout.name!r}")
        if unit.cell in seen:
            raise Refused(f"{unit}: two units on one cell (also {seen[unit.cell]})")
        seen[unit.cell] = unit
        index = layout.cell_index(unit.cell)
        terrain = layout.terrain_at(unit.cell)
        if unit.kind == "pot_onions":
            if terrain != Terrain.POT:
                raise Refused(f"{unit}: ({unit.x}, {unit.y}) is not a pot (it is {terrain.name.lower()})")
            if unit.cell not in reachable_pots:
                raise Refused(f"{unit}: the pot is not reachable by either chef")
            if bool((pot_onions[:, index] != 0).any()):
                raise Refused(f"{unit}: the pot is not empty")
        else:
            if terrain != Terrain.COUNTER:
                raise Refused(f"{unit}: ({unit.x}, {unit.y}) is not a counter (it is {terrain.name.lower()})")
            if unit.cell not in reachable_counters:
                raise Refused(f"{unit}: the counter is not reachable by either chef")
            if bool((objects[:, index] != Obj.EMPTY).any()):
                raise Refused(f"{unit}: the counter is occupied")


def apply_perturbations(layout: Layout, state: State, units: Sequence[UnitPerturbation]) -> State:
    """A new state with ``units`` applied to every game of ``state``; validated first, ``state`` is not modified."""
    units = list(units)
    validate_perturbations(layout, state, units)
    out = state.clone()
    for unit in units:
        index = layout.cell_index(unit.cell)
        if unit.kind == "pot_onions":
            out.pot_onions[:, index] = unit.count
            out.pot_tick[:, index] = THREE_ONION_START_TICK if unit.count == ONIONS_PER_SOUP else IDLE_TICK
        else:
            out.objects[:, index] = int(COUNTER_UNIT_OBJECT[unit.kind])
    return out


def apply_where_free(layout: Layout, state: State, units: Sequence[UnitPerturbation]) -> State:
    """``units`` added to every game of a (mid-game) batch wherever their cell is free, skipped where it is not.

    The estimated perturbed state s_hat of the paper's Assumption 1 (perturbations persist along a trajectory):
    an onion or dish goes on its counter when that counter is empty, onions go in a pot when it is empty. The units
    must be valid for the layout (checked against the standard start state); ``state`` is not modified.
    """
    units = list(units)
    validate_perturbations(layout, initial_state(layout), units)
    out = state.clone()
    for unit in units:
        index = layout.cell_index(unit.cell)
        if unit.kind == "pot_onions":
            free = out.pot_onions[:, index] == 0
            out.pot_onions[:, index] = torch.where(free, unit.count, out.pot_onions[:, index])
            tick = THREE_ONION_START_TICK if unit.count == ONIONS_PER_SOUP else IDLE_TICK
            out.pot_tick[:, index] = torch.where(free, tick, out.pot_tick[:, index])
        else:
            free = out.objects[:, index] == Obj.EMPTY
            out.objects[:, index] = torch.where(free, int(COUNTER_UNIT_OBJECT[unit.kind]), out.objects[:, index])
    return out


def perturbation_distance(layout: Layout, base: State, perturbed: State) -> int:
    """D(s, s'): the minimal number of unit perturbations turning ``base`` into ``perturbed`` (single games).

    ``ValueError`` when ``perturbed`` is not reachable from ``base`` by unit perturbations.
    """
    if base.batch_size != 1 or perturbed.batch_size != 1:
        raise Refused("perturbation_distance compares two single games")
    for name in ("pos", "ori", "held", "timestep"):
        if not torch.equal(getattr(base, name).cpu(), getattr(perturbed, name).cpu()):
            raise Refused(f"the states differ in {name}, which unit perturbations never change")
    units = diff_as_units(layout, base, perturbed)
    return len(units)


def diff_as_units(layout: Layout, base: State, perturbed: State) -> list[UnitPerturbation]:
    """The unit perturbations that turn single game ``base`` into ``perturbed`` (``ValueError`` if impossible)."""
    units: list[UnitPerturbation] = []
    b_obj, p_obj = base.objects[0].cpu(), perturbed.objects[0].cpu()
    b_pot, p_pot = base.pot_onions[0].cpu(), perturbed.pot_onions[0].cpu()
    p_tick = perturbed.pot_tick[0].cpu()
    for index in range(layout.num_cells):
        cell = layout.cell_at(index)
        if b_obj[index] != p_obj[index]:
            if b_obj[index] != Obj.EMPTY or int(p_obj[index]) not in (Obj.ONION, Obj.DISH):
                raise Refused(f"the counter at {cell} changed in a way no unit perturbation does")
            units.append(UnitPerturbation("onion" if p_obj[index] == Obj.ONION else "dish", *cell))
        if b_pot[index] != p_pot[index] or base.pot_tick[0, index] != p_tick[index]:
            count = int(p_pot[index])
            expected_tick = THREE_ONION_START_TICK if count == ONIONS_PER_SOUP else IDLE_TICK
            if b_pot[index] != 0 or count == 0 or int(p_tick[index]) != expected_tick:
                raise Refused(f"the pot at {cell} changed in a way no unit perturbation does")
            units.append(UnitPerturbation("pot_onions", *cell, count))
    validate_perturbations(layout, base, units)
    return units
