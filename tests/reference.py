"""Helpers shared by the tests that compare batlab with the reference overcooked_ai package (overcooked==0.2.1)."""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch

from core.sim.constants import COOK_TIME, DIRECTION_TUPLES
from core.sim.layout import Layout

ONION_ORDER = [{"ingredients": ["onion"] * 3}]


def reference_mdp(layout: Layout):
    """overcooked_ai's gridworld for ``layout`` with old dynamics and the single 3-onion order."""
    from overcooked.mdp.overcooked_mdp import OvercookedGridworld

    return OvercookedGridworld.from_grid(
        list(layout.rows),
        {"start_all_orders": ONION_ORDER, "old_dynamics": True, "layout_name": layout.name},
    )


def reference_action(index: int):
    from overcooked.mdp.actions import Action

    return Action.INDEX_TO_ACTION[index]


def _norm_object(obj: dict[str, Any] | None) -> dict[str, Any] | None:
    if obj is None:
        return None
    out = dict(obj)
    out["position"] = tuple(out["position"])
    if "_ingredients" in out:
        out["_ingredients"] = [dict(i, position=tuple(i["position"])) for i in out["_ingredients"]]
    return out


def normalise_state_dict(d: dict[str, Any]) -> dict[str, Any]:
    """A state dict with tuples for positions and objects sorted by position, so equal states compare equal."""
    return {
        "players": [
            {
                "position": tuple(p["position"]),
                "orientation": tuple(p["orientation"]),
                "held_object": _norm_object(p["held_object"]),
            }
            for p in d["players"]
        ],
        "objects": sorted((_norm_object(o) for o in d["objects"]), key=lambda o: (o["position"], o["name"])),
        "bonus_orders": list(d["bonus_orders"]),
        "all_orders": [{"ingredients": tuple(o["ingredients"])} for o in d["all_orders"]],
        "timestep": d["timestep"],
    }


def reference_encoding(mdp, state, horizon: int) -> np.ndarray:
    """(2, 26, H, W) from overcooked_ai's lossless_state_encoding (which is indexed [x, y, channel])."""
    per_player = mdp.lossless_state_encoding(state, horizon)
    return np.stack([np.transpose(np.asarray(p), (2, 1, 0)) for p in per_player])


def _soup(position, onions: int, tick: int) -> dict[str, Any]:
    return {
        "name": "soup",
        "position": position,
        "_ingredients": [{"name": "onion", "position": position} for _ in range(onions)],
        "cooking_tick": tick,
        "cook_time": COOK_TIME if tick >= 0 else -1,
    }


def random_state_dict(layout: Layout, rng: random.Random, *, horizon: int = 400) -> dict[str, Any]:
    """A random mid-game state in overcooked_ai's dict format: chefs anywhere on their reachable floor, holding
    anything, objects on random counters, pots empty, filling, cooking or ready, and a timestep that may be urgent."""
    floors = [sorted(area) for area in layout.reachable_floor]
    first = rng.choice(floors[0])
    second = rng.choice([c for c in floors[1] if c != first])
    players = []
    for position in (first, second):
        kind = rng.choice(["none", "none", "onion", "dish", "soup"])
        held = None
        if kind == "soup":
            held = _soup(position, 3, COOK_TIME)
        elif kind != "none":
            held = {"name": kind, "position": position}
        players.append({"position": position, "orientation": rng.choice(DIRECTION_TUPLES), "held_object": held})
    objects = []
    for counter in layout.counters:
        roll = rng.random()
        if roll < 0.15:
            objects.append({"name": "onion", "position": counter})
        elif roll < 0.25:
            objects.append({"name": "dish", "position": counter})
        elif roll < 0.3:
            objects.append(_soup(counter, 3, COOK_TIME))
    for pot in layout.pots:
        kind = rng.choice(["empty", "idle", "cooking", "ready"])
        if kind == "idle":
            objects.append(_soup(pot, rng.randint(1, 3), -1))
        elif kind == "cooking":
            objects.append(_soup(pot, 3, rng.randint(0, COOK_TIME - 1)))
        elif kind == "ready":
            objects.append(_soup(pot, 3, COOK_TIME))
    timestep = rng.choice([0, rng.randint(0, horizon - 1), horizon - 41, horizon - 40, horizon - 2])
    return {
        "players": players,
        "objects": objects,
        "bonus_orders": [],
        "all_orders": [{"ingredients": ("onion",) * 3}],
        "timestep": timestep,
    }


def to_numpy(obs: torch.Tensor) -> np.ndarray:
    return obs.cpu().numpy().astype(np.int64)
