"""overcooked_ai's ``.layout`` files in and out: a Python dict literal read without eval, checked against old dynamics.

A ``.layout`` file is the text of a Python dict (overcooked_ai reads it with ``eval``). We read it with ``ast.parse``
and our own walk that accepts only literals: dicts with string keys, lists, tuples, strings, numbers, True, False,
None, a sign on a number, and one call, ``float('inf')`` / ``float('-inf')`` (tutorial_3.layout's ``order_bonus``),
evaluated by hand. Anything else (names, attributes, other calls, lambdas, comprehensions, operators) is refused
with its line. Files over ``MAX_LAYOUT_FILE_BYTES`` are refused before parsing.

How each key is treated (batlab plays overcooked_ai's old dynamics with the one order, a 3-onion soup worth
``DELIVERY_REWARD`` that cooks ``COOK_TIME`` steps):

=================================  ===========================================================================
key                                treatment
=================================  ===========================================================================
``grid``                           used: rows stripped as overcooked_ai does, then ``Layout.from_grid`` (which
                                   refuses tomato dispensers ``T``, a third chef, missing stations, ...)
``start_state``                    used: players (positions must be the grid's ``1`` and ``2``), their held
                                   objects, objects on counters, soups in pots; its orders as below, timestep 0
``start_all_orders``               must be exactly one 3-onion order (``[]`` or a missing key means "every
                                   recipe" to overcooked_ai, tomato and 1-2 ingredient soups included: refused)
``start_bonus_orders``             must be empty or missing (batlab has no bonus orders)
``num_items_for_soup``,            must be 3
``max_num_ingredients``
``old_dynamics``                   must be True if given; a missing key is accepted (overcooked_ai's callers,
                                   human_aware_rl and batlab's interop, pass it when they load a layout)
``cook_time``, ``recipe_times``,   the 3-onion soup's cooking time, found with overcooked_ai's precedence
``onion_time``                     (cook_time, then recipe_times, then 3 x onion_time): must be 20
``delivery_reward``,               its value, likewise (delivery_reward, then recipe_values, then
``recipe_values``, ``onion_value`` 3 x onion_value): must be 20. So ``onion_value`` is not harmless: 21 makes the
                                   soup worth 63
``tomato_value``, ``tomato_time``  ignored (named): they price tomatoes, which batlab refuses anyway. As in
                                   overcooked_ai, each needs its onion twin, and the three ways to set a value
                                   (or a time) exclude each other
``rew_shaping_params``             None or overcooked_ai's defaults: matched; anything else ignored (named):
                                   batlab's shaped rewards are fixed (``core.sim.constants``)
``order_bonus``                    ignored (named): it multiplies bonus orders, which must be empty
``layout_name``                    ignored (named): the name comes from the file name, as in overcooked_ai
anything else                      refused by name
=================================  ===========================================================================
"""

from __future__ import annotations

import ast
import json
import math
import pprint
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from core.errors import Refused
from core.sim.constants import COOK_TIME, DELIVERY_REWARD, ONIONS_PER_SOUP
from core.sim.layout import Layout

MAX_LAYOUT_FILE_BYTES = 64 * 1024
ONION_SOUP_ORDER = {"ingredients": ["onion"] * ONIONS_PER_SOUP}
BASE_REW_SHAPING_PARAMS = {  # overcooked_ai's defaults, which batlab's shaped rewards are
    "PLACEMENT_IN_POT_REW": 3, "DISH_PICKUP_REWARD": 3, "SOUP_PICKUP_REWARD": 5,
    "DISH_DISP_DISTANCE_REW": 0, "POT_DISTANCE_REW": 0, "SOUP_DISTANCE_REW": 0,
}
USED_KEYS = ("grid", "start_state", "start_all_orders", "start_bonus_orders", "num_items_for_soup",
             "max_num_ingredients", "old_dynamics", "cook_time", "recipe_times", "onion_time", "delivery_reward",
             "recipe_values", "onion_value")
IGNORED_KEYS = ("tomato_value", "tomato_time", "rew_shaping_params", "order_bonus", "layout_name")
_PAIRED = (("onion_value", "tomato_value"), ("onion_time", "tomato_time"))  # overcooked_ai's Recipe.configure rules
_EXCLUSIVE = (("onion_value", "delivery_reward"), ("onion_value", "recipe_values"), ("recipe_values", "delivery_reward"),
              ("onion_time", "cook_time"), ("onion_time", "recipe_times"), ("recipe_times", "cook_time"))
_INFINITIES = {"inf": math.inf, "-inf": -math.inf, "infinity": math.inf, "-infinity": -math.inf}


@dataclass(frozen=True)
class LayoutFile:
    """A parsed ``.layout`` file: the kitchen, and the keys it had that batlab does not apply."""

    layout: Layout
    ignored_keys: tuple[str, ...]


# ---------------------------------------------------------------------------------------------- literal reading


def _literal(node: ast.AST) -> Any:
    """The value of a literal node; ``Refused`` naming the first construct that is not one."""
    if isinstance(node, ast.Constant):
        if isinstance(node.value, (str, int, float)) or node.value is None:
            return node.value
        raise Refused(f"line {node.lineno}: {type(node.value).__name__} constants are not allowed")
    if isinstance(node, ast.Dict):
        out: dict[Any, Any] = {}
        for key, value in zip(node.keys, node.values):
            if key is None:
                raise Refused(f"line {value.lineno}: '**' unpacking is not a literal")
            key_value = _literal(key)
            if not isinstance(key_value, str):
                raise Refused(f"line {key.lineno}: dict keys must be strings, got {key_value!r}")
            out[key_value] = _literal(value)
        return out
    if isinstance(node, (ast.List, ast.Tuple)):
        items = [_literal(item) for item in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        operand = _literal(node.operand)
        if isinstance(operand, bool) or not isinstance(operand, (int, float)):
            raise Refused(f"line {node.lineno}: a sign applies to numbers only")
        return -operand if isinstance(node.op, ast.USub) else operand
    if isinstance(node, ast.Call) and _is_float_infinity(node):
        return _INFINITIES[node.args[0].value.lower()]  # type: ignore[attr-defined]
    if isinstance(node, ast.Call):
        raise Refused(f"line {node.lineno}: a call ({ast.unparse(node.func)}(...)) is not a literal; the only call "
                      "accepted is float('inf')")
    raise Refused(f"line {getattr(node, 'lineno', '?')}: {type(node).__name__} ({ast.unparse(node)[:60]!r}) is not "
                  "a literal (a .layout file is data: dicts, lists, strings, numbers, True, False, None)")


def _is_float_infinity(node: ast.Call) -> bool:
    """``float('inf')`` or ``float('-inf')``: the one call found in overcooked_ai's own layout files."""
    return (isinstance(node.func, ast.Name) and node.func.id == "float" and len(node.args) == 1 and not node.keywords
            and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
            and node.args[0].value.lower() in _INFINITIES)


def read_literal(text: str) -> dict[str, Any]:
    """The dict a ``.layout`` file's text spells, read without eval; ``Refused`` for anything else."""
    size = len(text.encode("utf-8", errors="replace"))
    if size > MAX_LAYOUT_FILE_BYTES:
        raise Refused(f"the .layout file is {size} bytes, over the {MAX_LAYOUT_FILE_BYTES} byte limit")
    try:
        tree = ast.parse(text, mode="eval")
    except (SyntaxError, ValueError, RecursionError, MemoryError) as error:
        raise Refused(f"not a .layout file (a Python dict literal): {type(error).__name__}: {error}") from None
    try:
        value = _literal(tree.body)
    except RecursionError:
        raise Refused("the .layout file is nested too deeply") from None
    if not isinstance(value, dict):
        raise Refused(f"a .layout file is a dict, got {type(value).__name__}")
    return value


# ---------------------------------------------------------------------------------------------- semantics


def _orders_are_onion_soup(orders: Any) -> bool:
    return (isinstance(orders, (list, tuple)) and len(orders) == 1 and isinstance(orders[0], Mapping)
            and set(orders[0]) == {"ingredients"} and list(orders[0]["ingredients"]) == ONION_SOUP_ORDER["ingredients"])


def _check_orders(params: Mapping[str, Any], *, all_key: str, bonus_key: str) -> None:
    if all_key not in params:
        raise Refused(f"{all_key} is missing: overcooked_ai then allows every recipe; batlab's only order is "
                      f"{[ONION_SOUP_ORDER]}")
    if not _orders_are_onion_soup(params[all_key]):
        raise Refused(f"{all_key} = {params[all_key]!r}: batlab's only order is the 3-onion soup {[ONION_SOUP_ORDER]}")
    bonus = params.get(bonus_key, [])
    if bonus not in ([], ()):
        raise Refused(f"{bonus_key} = {bonus!r}: batlab has no bonus orders")


def _soup_setting(params: Mapping[str, Any], direct: str, per_recipe: str, per_onion: str) -> tuple[Any, str]:
    """The 3-onion soup's value (or time) by overcooked_ai's precedence, with the key(s) that set it."""
    if params.get(direct):
        return params[direct], f"{direct} = {params[direct]!r}"
    if params.get(per_recipe) is not None:
        values = params[per_recipe]
        if not isinstance(values, (list, tuple)) or len(values) != 1:
            raise Refused(f"{per_recipe} = {values!r}: needs one entry, for the one order")
        return values[0], f"{per_recipe} = {values!r}"
    tomato = "tomato" + per_onion[len("onion"):]
    if params.get(per_onion) and params.get(tomato):
        value = params[per_onion]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise Refused(f"{per_onion} = {value!r} must be a number")
        return value * ONIONS_PER_SOUP, f"{per_onion} = {value!r} (x {ONIONS_PER_SOUP} onions)"
    return 20, "overcooked_ai's default"


def _check_rules(params: Mapping[str, Any]) -> list[str]:
    """Refuse what batlab's old dynamics cannot play; return the harmless keys it ignores."""
    unknown = sorted(set(params) - set(USED_KEYS) - set(IGNORED_KEYS))
    if unknown:
        raise Refused(f"unknown key {unknown[0]!r} = {params[unknown[0]]!r} (known keys: "
                      f"{', '.join(USED_KEYS + IGNORED_KEYS)})")
    _check_orders(params, all_key="start_all_orders", bonus_key="start_bonus_orders")
    for first, second in _PAIRED:
        if (first in params) != (second in params):
            given, missing = (first, second) if first in params else (second, first)
            raise Refused(f"{given} without {missing}: overcooked_ai needs both")
    for first, second in _EXCLUSIVE:
        if first in params and second in params:
            raise Refused(f"{first} with {second}: overcooked_ai refuses the two together")
    for key in ("num_items_for_soup", "max_num_ingredients"):
        if key in params and params[key] != ONIONS_PER_SOUP:
            raise Refused(f"{key} = {params[key]!r}: batlab's soups hold {ONIONS_PER_SOUP} onions")
    if "old_dynamics" in params and params["old_dynamics"] is not True:
        raise Refused(f"old_dynamics = {params['old_dynamics']!r}: batlab simulates overcooked_ai's old dynamics "
                      "(a pot starts cooking at 3 onions)")
    for what, keys, wanted in (("value", ("delivery_reward", "recipe_values", "onion_value"), DELIVERY_REWARD),
                               ("cooking time", ("cook_time", "recipe_times", "onion_time"), COOK_TIME)):
        setting, source = _soup_setting(params, *keys)
        if setting != wanted:
            raise Refused(f"{source}: the 3-onion soup's {what} would be {setting!r}; batlab's is {wanted}")
    ignored = [key for key in IGNORED_KEYS if key in params]
    if params.get("rew_shaping_params") in (None, BASE_REW_SHAPING_PARAMS):
        ignored = [key for key in ignored if key != "rew_shaping_params"]
    return ignored


def _grid_rows(grid: Any) -> list[str]:
    """overcooked_ai's reading of ``grid``: split into lines, each stripped; blank first/last lines dropped."""
    if not isinstance(grid, str):
        raise Refused(f"grid must be a string, got {type(grid).__name__}")
    rows = [row.strip() for row in grid.split("\n")]
    while rows and not rows[0]:
        rows.pop(0)
    while rows and not rows[-1]:
        rows.pop()
    return rows


def read_layout_file(text: str, *, name: str) -> LayoutFile:
    """Parse a ``.layout`` file's text into a ``Layout`` called ``name`` and the keys it ignores (see the module)."""
    params = read_literal(text)
    if "grid" not in params:
        raise Refused("the .layout file has no 'grid'")
    layout = Layout.from_grid(_grid_rows(params["grid"]), name=name)
    try:
        ignored = _check_rules(params)
        start_state = params.get("start_state")
        if start_state is not None:
            if not isinstance(start_state, Mapping):
                raise Refused(f"start_state must be a dict, got {type(start_state).__name__}")
            if "all_orders" in start_state:
                _check_orders(start_state, all_key="all_orders", bonus_key="bonus_orders")
            elif start_state.get("bonus_orders", []) not in ([], ()):
                raise Refused(f"start_state bonus_orders = {start_state['bonus_orders']!r}: batlab has no bonus orders")
    except Refused as error:
        raise Refused(f"layout {name!r}: {error}") from None
    if start_state is not None:
        from core.sim.interop import with_start_state  # torch, needed only for a start state

        layout = with_start_state(layout, start_state)
    return LayoutFile(layout=layout, ignored_keys=tuple(ignored))


def parse_layout_file(text: str, *, name: str) -> Layout:
    """The kitchen of a ``.layout`` file's text (``read_layout_file`` also returns the keys it ignored)."""
    return read_layout_file(text, name=name).layout


# ---------------------------------------------------------------------------------------------- writing


def layout_to_file(layout: Layout) -> str:
    """``layout`` as ``.layout`` text that overcooked_ai's loader reads with the same grid, rules and start state.

    The rules are written out (old dynamics, the one order, cook time and reward). With a start state, call
    overcooked_ai's ``Recipe.configure({})`` before ``from_layout_name``: its loader builds the start state's orders
    before it configures recipes (its own ``old_dynamics_*_test.layout`` files need the same).
    """
    indent = " " * len('    "grid":  """')
    grid = ("\n" + indent).join(layout.rows)
    lines = [
        "{",
        f'    "grid":  """{grid}""",',
        '    "start_bonus_orders": [],',
        f'    "start_all_orders": [{json.dumps(ONION_SOUP_ORDER)}],',
        f'    "num_items_for_soup": {ONIONS_PER_SOUP},',
        f'    "cook_time": {COOK_TIME},',
        f'    "delivery_reward": {DELIVERY_REWARD},',
        '    "old_dynamics": True,',
        '    "rew_shaping_params": None,',
    ]
    if layout.start_state is not None:
        from core.sim.interop import state_to_dicts
        from core.sim.state import initial_state

        state = pprint.pformat(state_to_dicts(layout, initial_state(layout))[0], width=112, sort_dicts=True)
        lines.append('    "start_state": ' + state.replace("\n", "\n    ") + ",")
    lines[-1] = lines[-1].rstrip(",")
    return "\n".join(lines) + "\n}\n"
