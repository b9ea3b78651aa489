"""Conversion between batlab's batched ``State`` and overcooked_ai's ``OvercookedState.to_dict()`` format."""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Mapping, Sequence
from typing import Any

import torch

from core.errors import Refused
from core.sim.constants import (
    COOK_TIME,
    DIRECTION_TUPLES,
    IDLE_TICK,
    OBJECT_BY_NAME,
    OBJECT_NAMES,
    ONIONS_PER_SOUP,
    Obj,
)
from core.sim.layout import CHEF_SYMBOLS, Layout, StartState, Terrain
from core.sim.state import OBJ_DTYPE, Device, State, initial_state

ALL_ORDERS = [{"ingredients": ("onion",) * ONIONS_PER_SOUP}]


def _soup_dict(position: tuple[int, int], onions: int, tick: int) -> dict[str, Any]:
    is_idle = tick < 0
    is_ready = not is_idle and tick >= COOK_TIME
    return {
        "name": "soup",
        "position": position,
        "_ingredients": [{"name": "onion", "position": position} for _ in range(onions)],
        "cooking_tick": tick,
        "is_cooking": not is_idle and not is_ready,
        "is_ready": is_ready,
        "is_idle": is_idle,
        "cook_time": -1 if is_idle else COOK_TIME,
        "_cooking_tick": tick,
    }


def _object_dict(code: int, position: tuple[int, int]) -> dict[str, Any]:
    if code == Obj.SOUP:
        return _soup_dict(position, ONIONS_PER_SOUP, COOK_TIME)
    return {"name": OBJECT_NAMES[Obj(code)], "position": position}


def state_to_dicts(layout: Layout, state: State) -> list[dict[str, Any]]:
    """One overcooked_ai state dict per game (objects ordered by cell, counters and pots alike)."""
    cpu = state.to("cpu")
    out = []
    for b in range(cpu.batch_size):
        players = []
        for chef in range(2):
            position = layout.cell_at(int(cpu.pos[b, chef]))
            held = int(cpu.held[b, chef])
            players.append(
                {
                    "position": position,
                    "orientation": DIRECTION_TUPLES[int(cpu.ori[b, chef])],
                    "held_object": _object_dict(held, position) if held != Obj.EMPTY else None,
                }
            )
        objects = []
        for cell in range(layout.num_cells):
            position = layout.cell_at(cell)
            code = int(cpu.objects[b, cell])
            if code != Obj.EMPTY:
                objects.append(_object_dict(code, position))
            onions = int(cpu.pot_onions[b, cell])
            if onions > 0:
                objects.append(_soup_dict(position, onions, int(cpu.pot_tick[b, cell])))
        out.append(
            {
                "players": players,
                "objects": objects,
                "bonus_orders": [],
                "all_orders": [dict(order) for order in ALL_ORDERS],
                "timestep": int(cpu.timestep[b]),
            }
        )
    return out


def _is_integer(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _cell(value: Any, where: str, layout: Layout) -> tuple[int, int]:
    if not isinstance(value, Sequence) or len(value) != 2 or not all(_is_integer(v) for v in value):
        raise Refused(f"{where}: position must be a pair of integers, got {value!r}")
    cell = (int(value[0]), int(value[1]))
    if not layout.in_bounds(cell):
        raise Refused(f"{where}: position {cell} is off the {layout.width}x{layout.height} grid")
    return cell


def _soup_fields(obj: Mapping[str, Any], where: str) -> tuple[int, int]:
    ingredients = obj.get("_ingredients", [])
    names = [i.get("name") if isinstance(i, Mapping) else i for i in ingredients]
    if any(name != "onion" for name in names):
        raise Refused(f"{where}: only onion soups are supported, got ingredients {names}")
    onions = len(names)
    if not 1 <= onions <= ONIONS_PER_SOUP:
        raise Refused(f"{where}: a soup holds 1 to {ONIONS_PER_SOUP} onions, got {onions}")
    tick = obj.get("cooking_tick", obj.get("_cooking_tick", IDLE_TICK))
    if not _is_integer(tick):
        raise Refused(f"{where}: cooking_tick must be an integer, got {tick!r}")
    tick = int(tick)
    cook_time = obj.get("cook_time", -1)
    if tick >= 0 and cook_time not in (-1, None, COOK_TIME):
        raise Refused(f"{where}: cook_time must be {COOK_TIME}, got {cook_time}")
    if tick < IDLE_TICK or tick > COOK_TIME:
        raise Refused(f"{where}: cooking_tick must be in -1..{COOK_TIME}, got {tick}")
    if tick >= 0 and onions != ONIONS_PER_SOUP:
        raise Refused(f"{where}: only 3-onion soups cook (old dynamics), got {onions} onions cooking")
    return onions, tick


def _loose_object(obj: Any, where: str) -> int:
    """The code of a held or countertop object; soups there must be finished 3-onion soups."""
    if not isinstance(obj, Mapping) or "name" not in obj:
        raise Refused(f"{where}: an object must be a dict with a 'name', got {obj!r}")
    name = obj["name"]
    if name not in OBJECT_BY_NAME:
        raise Refused(f"{where}: unsupported object {name!r} (supported: onion, dish, soup)")
    if name == "soup":
        onions, tick = _soup_fields(obj, where)
        if onions != ONIONS_PER_SOUP or tick < COOK_TIME:
            raise Refused(f"{where}: a soup outside a pot must be a finished 3-onion soup")
    return int(OBJECT_BY_NAME[name])


def state_from_dicts(layout: Layout, dicts: Sequence[Mapping[str, Any]], *, device: Device = "cpu") -> State:
    """Build a batch from overcooked_ai state dicts (one per game); ``ValueError`` naming the first problem."""
    if isinstance(dicts, Mapping):
        raise Refused("state_from_dicts takes a list of state dicts (one per game), got a single dict")
    if len(dicts) == 0:
        raise Refused("state_from_dicts needs at least one state dict")
    n = layout.num_cells
    batch = len(dicts)
    pos = torch.zeros(batch, 2, dtype=torch.long)
    ori = torch.zeros(batch, 2, dtype=torch.long)
    held = torch.zeros(batch, 2, dtype=OBJ_DTYPE)
    objects = torch.zeros(batch, n, dtype=OBJ_DTYPE)
    pot_onions = torch.zeros(batch, n, dtype=OBJ_DTYPE)
    pot_tick = torch.full((batch, n), IDLE_TICK, dtype=OBJ_DTYPE)
    timestep = torch.zeros(batch, dtype=torch.long)
    for b, d in enumerate(dicts):
        if not isinstance(d, Mapping) or "players" not in d:
            raise Refused(f"state {b}: expected an overcooked_ai state dict with 'players' and 'objects'")
        players = d["players"]
        if not isinstance(players, Sequence) or not all(isinstance(p, Mapping) for p in players):
            raise Refused(f"state {b}: 'players' must be a list of player dicts")
        if len(players) != 2:
            raise Refused(f"state {b}: exactly 2 players are supported, got {len(players)}")
        for chef, player in enumerate(players):
            where = f"state {b}, player {chef}"
            cell = _cell(player.get("position"), where, layout)
            if layout.terrain_at(cell) != Terrain.FLOOR:
                raise Refused(f"{where}: position {cell} is not a floor cell")
            orientation = tuple(player.get("orientation", ()))
            if orientation not in DIRECTION_TUPLES:
                raise Refused(f"{where}: orientation must be one of {DIRECTION_TUPLES}, got {orientation}")
            pos[b, chef] = layout.cell_index(cell)
            ori[b, chef] = DIRECTION_TUPLES.index(orientation)
            if player.get("held_object") is not None:
                held[b, chef] = _loose_object(player["held_object"], f"{where}, held object")
        if pos[b, 0] == pos[b, 1]:
            raise Refused(f"state {b}: both players stand on {layout.cell_at(int(pos[b, 0]))}")
        if not isinstance(d.get("objects", []), Sequence):
            raise Refused(f"state {b}: 'objects' must be a list of object dicts")
        for k, obj in enumerate(d.get("objects", [])):
            where = f"state {b}, object {k}"
            if not isinstance(obj, Mapping):
                raise Refused(f"{where}: an object must be a dict, got {obj!r}")
            cell = _cell(obj.get("position"), where, layout)
            index = layout.cell_index(cell)
            terrain = layout.terrain_at(cell)
            if terrain == Terrain.POT:
                if obj.get("name") != "soup":
                    raise Refused(f"{where}: only a soup can be in the pot at {cell}, got {obj.get('name')!r}")
                if pot_onions[b, index] > 0:
                    raise Refused(f"{where}: two soups in the pot at {cell}")
                onions, tick = _soup_fields(obj, where)
                pot_onions[b, index], pot_tick[b, index] = onions, tick
            elif terrain == Terrain.COUNTER:
                if objects[b, index] != Obj.EMPTY:
                    raise Refused(f"{where}: two objects on the counter at {cell}")
                objects[b, index] = _loose_object(obj, where)
            else:
                raise Refused(f"{where}: objects lie on counters or in pots, {cell} is neither")
        t = d.get("timestep", 0)
        if not _is_integer(t) or t < 0:
            raise Refused(f"state {b}: timestep must be a non-negative integer, got {t!r}")
        timestep[b] = int(t)
    return State(pos, ori, held, objects, pot_onions, pot_tick, timestep).to(device)


def with_start_state(layout: Layout, state_dict: Mapping[str, Any]) -> Layout:
    """``layout`` whose games start from ``state_dict`` (an overcooked_ai state dict with the chefs on the grid's
    ``1`` and ``2`` and timestep 0); one equal to the standard start gives the layout without a start state, so
    equal kitchens compare equal. ``Refused`` naming the first problem."""
    layout = dataclasses.replace(layout, start_state=None)
    if not isinstance(state_dict, Mapping):
        raise Refused(f"layout {layout.name!r}: start_state must be a state dict, got {type(state_dict).__name__}")
    try:
        state = state_from_dicts(layout, [state_dict])
    except Refused as error:
        raise Refused(f"layout {layout.name!r}: start_state: {error}") from None
    if int(state.timestep[0]) != 0:
        raise Refused(f"layout {layout.name!r}: start_state: timestep must be 0, got {int(state.timestep[0])}")
    for chef, (symbol, cell) in enumerate(zip(CHEF_SYMBOLS, layout.start_positions)):
        at = layout.cell_at(int(state.pos[0, chef]))
        if at != cell:
            raise Refused(f"layout {layout.name!r}: start_state: player {chef} stands on {at}, but the grid's chef "
                          f"{symbol!r} starts on {cell} (move the {symbol!r} in the grid)")
    if state.equal(initial_state(layout)):
        return layout
    start = StartState(**{name: tuple(int(v) for v in getattr(state, name)[0].tolist())
                          for name in ("pos", "ori", "held", "objects", "pot_onions", "pot_tick")})
    return dataclasses.replace(layout, start_state=start)
