"""Games in and out as overcooked_ai trajectory JSON (what its ``StateVisualizer`` and ``AgentEvaluator`` read).

The format (overcooked_ai's ``AgentEvaluator.save_traj_as_json``): a dict of lists with one entry per episode,
``ep_states`` (``OvercookedState.to_dict()`` dicts), ``ep_actions`` (joint actions: a direction ``[dx, dy]``, ``[0,
0]`` for stay, or ``"interact"``), ``ep_rewards`` (the team's sparse reward of each step), ``ep_dones``,
``ep_returns``, ``ep_lengths``, ``mdp_params`` (``layout_name``, ``terrain`` and ``start_player_positions``: the
kitchen as ``OvercookedGridworld.from_grid`` makes it, plus its orders and reward shaping) and ``env_params``
(``horizon``). ``ep_states[i][t]`` is the state *before* ``ep_actions[i][t]``, so an episode of T steps lists T
states; batlab keeps the state after the last step too, and writes it into the episode's ``metadatas`` entry as
``final_state`` (readers that do not know it ignore it).

Imports are checked, not trusted: the kitchen must parse (onion-only: tomatoes, bonus orders, other recipes and
new dynamics are refused by name), every state must convert through ``core.sim.interop``, and replaying the actions
with batlab's simulator (old dynamics) must give the recorded next states and rewards. Files above
``MAX_TRAJECTORY_BYTES`` or episodes above ``MAX_TRAJECTORY_STEPS`` are refused before they are parsed further.
"""

from __future__ import annotations

import json
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import fields
from typing import Any

import torch

from core.errors import Refused
from core.sim.constants import (
    DIRECTION_TUPLES,
    DISH_PICKUP_REWARD,
    NUM_ACTIONS,
    NUM_CHEFS,
    ONIONS_PER_SOUP,
    PLACEMENT_IN_POT_REW,
    SOUP_PICKUP_REWARD,
    Action,
)
from core.sim.dynamics import step as sim_step
from core.sim.interop import ALL_ORDERS, state_from_dicts, state_to_dicts
from core.sim.layout import CHEF_SYMBOLS, Layout
from core.sim.layouts import layout_names, load_layout
from core.sim.state import State

MAX_TRAJECTORY_BYTES = 16 * 2**20
"""Largest trajectory JSON accepted (a 400-step episode is about 0.5 MB)."""
MAX_TRAJECTORY_STEPS = 10_000
"""Longest episode accepted."""

ACTION_JSON: tuple[Any, ...] = (*[list(d) for d in DIRECTION_TUPLES], [0, 0], "interact")
"""overcooked_ai's JSON form of each ``Action`` (by index)."""
REW_SHAPING_PARAMS = {
    "PLACEMENT_IN_POT_REW": PLACEMENT_IN_POT_REW,
    "DISH_PICKUP_REWARD": DISH_PICKUP_REWARD,
    "SOUP_PICKUP_REWARD": SOUP_PICKUP_REWARD,
    "DISH_DISP_DISTANCE_REW": 0,
    "POT_DISTANCE_REW": 0,
    "SOUP_DISTANCE_REW": 0,
}
# Tried in this order when actions are reconstructed from states: standing still before moving, interacting last.
_INFERENCE_ORDER = (Action.STAY, Action.NORTH, Action.SOUTH, Action.EAST, Action.WEST, Action.INTERACT)


# ---------------------------------------------------------------------------------------------------- out


def _as_batch(states: State | Sequence[State]) -> State:
    return states if isinstance(states, State) else State.cat([s.to("cpu") for s in states])


def _joint_actions(actions: Any, steps: int) -> list[tuple[int, int]]:
    values = actions.tolist() if isinstance(actions, torch.Tensor) else [list(a) for a in actions]
    if len(values) != steps or any(len(a) != NUM_CHEFS for a in values):
        raise Refused(f"expected {steps} joint actions of {NUM_CHEFS} chefs, got {len(values)}")
    out = []
    for t, joint in enumerate(values):
        if not all(_is_int(a) and 0 <= a < NUM_ACTIONS for a in joint):
            raise Refused(f"step {t}: actions are integers in 0..{NUM_ACTIONS - 1}, got {joint}")
        out.append((int(joint[0]), int(joint[1])))
    return out


def mdp_params(layout: Layout) -> dict[str, Any]:
    """overcooked_ai's ``mdp_params`` of ``layout`` (``OvercookedGridworld(**mdp_params)`` rebuilds it)."""
    starts = [None] * NUM_CHEFS
    terrain = []
    for y, row in enumerate(layout.rows):
        for x, symbol in enumerate(row):
            if symbol in CHEF_SYMBOLS:
                starts[CHEF_SYMBOLS.index(symbol)] = [x, y]
        terrain.append([" " if symbol in CHEF_SYMBOLS else symbol for symbol in row])
    return {
        "layout_name": layout.name,
        "terrain": terrain,
        "start_player_positions": starts,
        "start_bonus_orders": [],
        "rew_shaping_params": dict(REW_SHAPING_PARAMS),
        "start_all_orders": [{"ingredients": ["onion"] * ONIONS_PER_SOUP}],
        "old_dynamics": True,
    }


def trajectory_to_overcooked(
    layout: Layout,
    states: State | Sequence[State],
    actions: Any,
    rewards: Sequence[int],
    *,
    metadata: Mapping[str, Any] | None = None,
    horizon: int | None = None,
) -> dict[str, Any]:
    """One game as an overcooked_ai trajectory dict (one episode; ``json.dumps`` it to write the file).

    Args:
        states: the ``T + 1`` states of the game (before every step and after the last), as one-game ``State``s or
            one batched ``State``.
        actions: ``T`` joint actions (``(T, 2)`` ``Action`` indices).
        rewards: the team's sparse reward of each of the ``T`` steps.
        metadata: JSON-able facts about the game (agent, seed, ...), written into ``metadatas``.
        horizon: the episode horizon written into ``env_params`` (default ``T``).
    """
    steps = len(rewards)
    batch = _as_batch(states)
    if batch.batch_size != steps + 1:
        raise Refused(f"a game of {steps} steps has {steps + 1} states, got {batch.batch_size}")
    joint = _joint_actions(actions, steps)
    dicts = state_to_dicts(layout, batch)
    return {
        "ep_states": [dicts[:-1]],
        "ep_actions": [[[ACTION_JSON[a], ACTION_JSON[b]] for a, b in joint]],
        "ep_rewards": [[int(r) for r in rewards]],
        "ep_dones": [[t == steps - 1 for t in range(steps)]],
        "ep_returns": [int(sum(rewards))],
        "ep_lengths": [steps],
        "mdp_params": [mdp_params(layout)],
        "env_params": [{"horizon": int(horizon or steps), "start_state_fn": None, "_variable_mdp": False}],
        "metadatas": [{**dict(metadata or {}), "final_state": dicts[-1]}],
    }


def infer_joint_actions(layout: Layout, states: State | Sequence[State], rewards: Sequence[int]) -> list[tuple[int, int]]:
    """Joint actions that replay ``states`` (``T + 1``) with ``rewards`` (``T``), for games stored without their
    actions: where several lead to the same next state (a chef blocked by a wall, or interacting with nothing), the
    first in ``_INFERENCE_ORDER`` is taken, so the replay is exact though the action may not be the one played."""
    batch = _as_batch(states)
    steps = batch.batch_size - 1
    order = torch.tensor([int(a) for a in _INFERENCE_ORDER])
    joint = torch.cartesian_prod(order, order)  # (36, 2)
    games = torch.arange(steps).repeat_interleave(len(joint))
    before, after = batch.index(games), batch.index(games + 1)
    played, sparse, _ = sim_step(layout, before, joint.repeat(steps, 1))
    reward = torch.as_tensor(list(rewards), dtype=torch.long).repeat_interleave(len(joint))
    match = (_same_games(played, after) & (sparse.sum(1) == reward)).view(steps, len(joint))
    missing = (~match.any(1)).nonzero()
    if len(missing):
        raise Refused(f"step {int(missing[0])}: no joint action leads to the next stored state")
    return [tuple(joint[int(i)].tolist()) for i in match.int().argmax(1)]


def _same_games(a: State, b: State) -> torch.Tensor:
    """(B,) whether game ``b`` of two batches is the same state."""
    same = torch.ones(a.batch_size, dtype=torch.bool)
    for f in fields(State):
        x, y = getattr(a, f.name), getattr(b, f.name)
        same &= (x == y).view(a.batch_size, -1).all(1)
    return same


# ---------------------------------------------------------------------------------------------------- in


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _episode_list(data: Mapping[str, Any], key: str, episode: int) -> Any:
    if key not in data:
        raise Refused(f"not an overcooked_ai trajectory: no {key!r}")
    value = data[key]
    if not isinstance(value, list) or len(value) <= episode:
        raise Refused(f"{key!r} must be a list with an entry per episode (episode {episode} is missing)")
    return value[episode]


def _optional_entry(data: Mapping[str, Any], key: str, episode: int) -> dict[str, Any]:
    """The episode's dict under an optional per-episode key (``env_params``, ``metadatas``), or an empty one."""
    value = data.get(key)
    entry = value[episode] if isinstance(value, list) and len(value) > episode else None
    return dict(entry) if isinstance(entry, Mapping) else {}


def _check_orders(orders: Any, where: str) -> None:
    if not isinstance(orders, list):
        raise Refused(f"{where}: orders must be a list, got {type(orders).__name__}")
    for order in orders:
        ingredients = order.get("ingredients") if isinstance(order, Mapping) else None
        if not isinstance(ingredients, (list, tuple)) or len(ingredients) > ONIONS_PER_SOUP:
            raise Refused(f"{where}: an order lists up to {ONIONS_PER_SOUP} ingredients, got {order!r}")
        others = sorted({str(i) for i in ingredients} - {"onion"})
        if others:
            raise Refused(f"{where}: orders with {', '.join(others)} are not supported (batlab simulates "
                          f"onion-only soups), got the order {order!r}")


def layout_from_mdp_params(params: Any) -> Layout:
    """The kitchen of an overcooked_ai ``mdp_params`` dict: its ``terrain`` and ``start_player_positions`` (or, with
    no terrain, the built-in layout named ``layout_name``); what batlab does not simulate is refused by name."""
    if not isinstance(params, Mapping):
        raise Refused(f"mdp_params must be a dict, got {type(params).__name__}")
    if params.get("old_dynamics", True) is not True:
        raise Refused("mdp_params: old_dynamics is false; batlab simulates overcooked_ai's old dynamics only")
    if params.get("start_bonus_orders"):
        raise Refused("mdp_params: bonus orders (start_bonus_orders) are not supported")
    if params.get("num_items_for_soup", ONIONS_PER_SOUP) != ONIONS_PER_SOUP:
        raise Refused(f"mdp_params: num_items_for_soup must be {ONIONS_PER_SOUP}")
    _check_orders(params.get("start_all_orders") or ALL_ORDERS, "mdp_params start_all_orders")
    shaping = params.get("rew_shaping_params")
    if shaping is not None:
        if not isinstance(shaping, Mapping):
            raise Refused("mdp_params: rew_shaping_params must be a dict")
        differ = {k: v for k, v in shaping.items() if k in REW_SHAPING_PARAMS and v != REW_SHAPING_PARAMS[k]}
        if differ:
            raise Refused(f"mdp_params: reward shaping {differ} differs from batlab's {REW_SHAPING_PARAMS}")
    name = params.get("layout_name", "imported")
    name = name if isinstance(name, str) and name else "imported"
    terrain = params.get("terrain")
    if terrain is None:
        if name not in layout_names():
            raise Refused(f"mdp_params has no terrain and its layout_name {name!r} is not a batlab layout")
        return load_layout(name)
    if not isinstance(terrain, list) or not all(isinstance(row, (list, str)) for row in terrain):
        raise Refused("mdp_params: terrain must be a list of rows")
    rows = [list(row) for row in terrain]
    if not all(isinstance(c, str) and len(c) == 1 for row in rows for c in row):
        raise Refused("mdp_params: terrain rows must hold one-character cells")
    starts = params.get("start_player_positions")
    if not isinstance(starts, list) or len(starts) != NUM_CHEFS:
        raise Refused(f"mdp_params: start_player_positions must list {NUM_CHEFS} positions, got {starts!r}")
    for chef, position in enumerate(starts):
        if not (isinstance(position, (list, tuple)) and len(position) == 2 and all(_is_int(v) for v in position)):
            raise Refused(f"mdp_params: start position of chef {chef} must be [x, y], got {position!r}")
        x, y = position
        if not (0 <= y < len(rows) and 0 <= x < len(rows[y]) and rows[y][x] == " "):
            raise Refused(f"mdp_params: start position {list(position)} of chef {chef} is not a floor cell")
        rows[y][x] = CHEF_SYMBOLS[chef]
    return Layout.from_grid(["".join(row) for row in rows], name=name[:64])


def _parse_action(value: Any, where: str) -> int:
    if value == "interact":
        return int(Action.INTERACT)
    if isinstance(value, (list, tuple)) and len(value) == 2 and all(_is_int(v) for v in value):
        for index, known in enumerate(ACTION_JSON[:-1]):
            if list(value) == known:
                return index
    raise Refused(f"{where}: an action is [dx, dy] (a direction or [0, 0]) or 'interact', got {value!r}")


def trajectory_from_overcooked(
    data: Any, *, episode: int | None = None
) -> tuple[Layout, State, list[tuple[int, int]], list[int], dict[str, Any]]:
    """One episode of an overcooked_ai trajectory dict, checked (see the module docstring).

    Returns ``(layout, states, actions, rewards, metadata)``: the ``T + 1`` states as one batched ``State``
    (the last one replayed by batlab's simulator when the file does not carry it), ``T`` joint actions, ``T`` team
    rewards, and the episode's metadata with ``horizon`` (from ``env_params``) and ``layout_name``. ``episode``
    picks one of several episodes; a file with several needs it.
    """
    if not isinstance(data, Mapping):
        raise Refused(f"an overcooked_ai trajectory is a JSON object, got {type(data).__name__}")
    count = len(data.get("ep_states") or [])
    if episode is None:
        if count != 1:
            raise Refused(f"the trajectory holds {count} episodes; choose one (episode=0..{count - 1})")
        episode = 0
    if not _is_int(episode) or not 0 <= episode < count:
        raise Refused(f"episode must be in 0..{count - 1}, got {episode!r}")
    state_dicts, actions_json = _episode_list(data, "ep_states", episode), _episode_list(data, "ep_actions", episode)
    rewards_json = _episode_list(data, "ep_rewards", episode)
    if not all(isinstance(v, list) for v in (state_dicts, actions_json, rewards_json)):
        raise Refused("ep_states, ep_actions and ep_rewards must hold a list per episode")
    steps = len(actions_json)
    if steps > MAX_TRAJECTORY_STEPS:
        raise Refused(f"the episode has {steps} steps; at most {MAX_TRAJECTORY_STEPS} are accepted")
    if not 1 <= steps == len(state_dicts) == len(rewards_json):
        raise Refused(f"an episode lists one state, joint action and reward per step, got {len(state_dicts)} "
                      f"states, {steps} actions and {len(rewards_json)} rewards")
    layout = layout_from_mdp_params(_episode_list(data, "mdp_params", episode))
    env_params, metadata = _optional_entry(data, "env_params", episode), _optional_entry(data, "metadatas", episode)
    final = metadata.pop("final_state", None)
    for t, d in enumerate(state_dicts):
        if isinstance(d, Mapping):
            _check_orders(d.get("all_orders") or [], f"state {t}")
            if d.get("bonus_orders"):
                raise Refused(f"state {t}: bonus orders are not supported")
    states = state_from_dicts(layout, state_dicts)
    joint = []
    for t, pair in enumerate(actions_json):
        if not isinstance(pair, (list, tuple)) or len(pair) != NUM_CHEFS:
            raise Refused(f"step {t}: a joint action lists {NUM_CHEFS} actions, got {pair!r}")
        joint.append((_parse_action(pair[0], f"step {t}, chef 0"), _parse_action(pair[1], f"step {t}, chef 1")))
    if not all(_is_int(r) or (isinstance(r, float) and r.is_integer()) for r in rewards_json):
        raise Refused("ep_rewards must be whole numbers (the team's sparse reward of each step)")
    rewards = [int(r) for r in rewards_json]
    states = _replayed(layout, states, joint, rewards, final)
    horizon = env_params.get("horizon")
    metadata.update(layout_name=layout.name, horizon=horizon if _is_int(horizon) else None)
    return layout, states, joint, rewards, metadata


def _replayed(layout: Layout, states: State, joint: list[tuple[int, int]], rewards: list[int], final: Any) -> State:
    """``states`` with the state after the last step appended, once batlab's replay of every step agrees."""
    played, sparse, _ = sim_step(layout, states, torch.tensor(joint, dtype=torch.long))
    same = _same_games(played.index(slice(0, len(joint) - 1)), states.index(slice(1, None)))
    wrong = (~same).nonzero()
    if len(wrong):
        t = int(wrong[0])
        raise Refused(f"step {t}: replaying the recorded joint action {list(joint[t])} with old dynamics does not "
                      f"give the recorded state {t + 1} (new-dynamics games, or an inconsistent file, are refused)")
    team = sparse.sum(1).tolist()
    for t, (got, recorded) in enumerate(zip(team, rewards)):
        if got != recorded:
            raise Refused(f"step {t}: the recorded reward is {recorded}, the replay gives {got}")
    last = played.index(len(joint) - 1)
    if final is not None:
        try:
            recorded_final = state_from_dicts(layout, [final])
        except ValueError as exc:
            raise Refused(f"metadatas final_state: {exc}") from None
        if not _same_games(recorded_final, last).all():
            raise Refused("metadatas final_state differs from the replay of the last step")
    return State.cat([states, last])


def load_overcooked_json(text: str | bytes, *, episode: int | None = None):
    """``trajectory_from_overcooked`` of a JSON document, refused above ``MAX_TRAJECTORY_BYTES`` before parsing."""
    size = len(text.encode() if isinstance(text, str) else text)
    if size > MAX_TRAJECTORY_BYTES:
        raise Refused(f"the trajectory file is {size} bytes; at most {MAX_TRAJECTORY_BYTES} are accepted")
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise Refused(f"not valid JSON: {exc}") from None
    return trajectory_from_overcooked(data, episode=episode)


def known_layout(layout: Layout) -> Layout:
    """The known layout (built-in or imported) with ``layout``'s grid (by its name first, then any), so a stored game
    can be replayed by name; ``Refused`` when batlab has no such kitchen."""
    known = layout_names()
    names = [layout.name] if layout.name in known else []
    for name in names + [n for n in known if n != layout.name]:
        if load_layout(name).rows == layout.rows:
            return load_layout(name)
    raise Refused(f"the trajectory's kitchen {layout.name!r} is not a batlab layout (grid {list(layout.rows)}): "
                  "import it first (batlab layouts import FILE, or the dashboard's kitchen upload)")


__all__ = [
    "MAX_TRAJECTORY_BYTES",
    "MAX_TRAJECTORY_STEPS",
    "infer_joint_actions",
    "known_layout",
    "layout_from_mdp_params",
    "load_overcooked_json",
    "mdp_params",
    "trajectory_from_overcooked",
    "trajectory_to_overcooked",
]
