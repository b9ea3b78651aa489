"""Every problem of a kitchen grid at once, for the grid editor's live check: the grid rules of ``core.sim.layout``
and whether the chefs can reach the stations and ever deliver a soup.

``Layout.from_grid`` stops at the first problem; an editor needs them all, and it needs more than a well-formed grid:
a pot walled in by counters, or two chefs each shut in with half the stations and no counter between them, parse but
can never score. Chefs walk on floor (``' '``, ``'1'``, ``'2'``); they use a station or counter next to floor they can
reach; and two chefs in separate rooms can pass things over a counter that both rooms touch.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

from core.errors import Refused
from core.sim.constants import DIRECTION_DELTAS
from core.sim.layout import CHEF_SYMBOLS, TERRAIN_BY_SYMBOL, Cell, Layout

STATIONS = (("P", "pot"), ("O", "onion dispenser"), ("D", "dish dispenser"), ("S", "serving window"))
WALKABLE = (" ", *CHEF_SYMBOLS)
LISTED_CELLS = 4
"""At most this many cells are named in one problem (a blank grid has floor all along its border)."""


def _cells_text(cells: Sequence[Cell]) -> str:
    named = ", ".join(f"row {y}, column {x}" for x, y in cells[:LISTED_CELLS])
    return named + (f" and {len(cells) - LISTED_CELLS} more" if len(cells) > LISTED_CELLS else "")


def _symbol_problems(rows: Sequence[str]) -> list[str]:
    """Unknown symbols, tomatoes, extra or repeated chefs, missing chefs and stations, floor on the border."""
    problems, chefs = [], {}
    height, width = len(rows), len(rows[0])
    border = []
    for y, row in enumerate(rows):
        for x, symbol in enumerate(row):
            if symbol in CHEF_SYMBOLS:
                chefs.setdefault(symbol, []).append((x, y))
            elif symbol == "T":
                problems.append(f"tomato dispenser 'T' at row {y}, column {x}: batlab simulates onion-only soups")
            elif symbol in "3456789":
                problems.append(f"chef start {symbol!r} at row {y}, column {x}: batlab plays two chefs ('1' and '2')")
            elif symbol not in TERRAIN_BY_SYMBOL:
                problems.append(f"unknown symbol {symbol!r} at row {y}, column {x} (allowed: 'X', 'O', 'D', 'P', "
                                "'S', '1', '2' and space)")
            if symbol in WALKABLE and (x in (0, width - 1) or y in (0, height - 1)):
                border.append((x, y))
    for symbol in CHEF_SYMBOLS:
        cells = chefs.get(symbol, [])
        if not cells:
            problems.append(f"missing chef start {symbol!r} (two chefs are required)")
        elif len(cells) > 1:
            problems.append(f"chef {symbol} appears {len(cells)} times ({_cells_text(cells)}); place it once")
    for symbol, what in STATIONS:
        if not any(symbol in row for row in rows):
            problems.append(f"no {what} ({symbol!r}) in the grid")
    if border:
        problems.append(f"floor on the border at {_cells_text(border)}: the kitchen must be walled in (chefs "
                        "would walk off the grid)")
    return problems


def _room(rows: Sequence[str], start: Cell) -> frozenset[Cell]:
    """The floor cells a chef can walk to from ``start`` (ignoring the other chef)."""
    seen, queue = {start}, deque([start])
    while queue:
        x, y = queue.popleft()
        for dx, dy in DIRECTION_DELTAS:
            nx, ny = x + dx, y + dy
            if 0 <= ny < len(rows) and 0 <= nx < len(rows[ny]) and (nx, ny) not in seen and rows[ny][nx] in WALKABLE:
                seen.add((nx, ny))
                queue.append((nx, ny))
    return frozenset(seen)


def _touched(rows: Sequence[str], room: frozenset[Cell]) -> frozenset[Cell]:
    """The non-floor cells next to ``room``: what a chef in it can use."""
    out = set()
    for x, y in room:
        for dx, dy in DIRECTION_DELTAS:
            nx, ny = x + dx, y + dy
            if 0 <= ny < len(rows) and 0 <= nx < len(rows[ny]) and rows[ny][nx] not in WALKABLE:
                out.add((nx, ny))
    return frozenset(out)


def reachability_problems(rows: Sequence[str]) -> list[str]:
    """Stations no chef can reach, chefs who can reach no station, and teams that can never deliver a soup."""
    starts = {s: (x, y) for y, row in enumerate(rows) for x, s in enumerate(row) if s in CHEF_SYMBOLS}
    touched = {s: _touched(rows, _room(rows, cell)) for s, cell in starts.items()}
    kinds = {s: {rows[y][x] for x, y in cells} & {k for k, _ in STATIONS} for s, cells in touched.items()}
    problems = []
    any_station = any(k in row for row in rows for k, _ in STATIONS)
    for symbol, cell in sorted(starts.items()):
        if any_station and not kinds[symbol]:
            problems.append(f"chef {symbol} (row {cell[1]}, column {cell[0]}) can reach no pot, dispenser or "
                            "serving window: it could only stand around")
    reached = set().union(*kinds.values()) if kinds else set()
    for symbol, what in STATIONS:
        if any(symbol in row for row in rows) and starts and symbol not in reached:
            problems.append(f"no chef can reach a {what}: every {symbol!r} is walled off (a station is used from "
                            "the floor next to it)")
    if problems or len(starts) < 2 or not all(any(k in row for row in rows) for k, _ in STATIONS):
        return problems  # a missing station or chef is named already: "cannot deliver" would say it again
    one, two = (touched[s] for s in CHEF_SYMBOLS)
    shared = {c for c in one & two if rows[c[1]][c[0]] == "X"}
    teams = [kinds["1"] | kinds["2"]] if shared or starts["2"] in _room(rows, starts["1"]) else list(kinds.values())
    if not any(len(team) == len(STATIONS) for team in teams):
        reach = "; ".join(f"chef {s} reaches only {', '.join(w for k, w in STATIONS if k in kinds[s])}"
                          for s in CHEF_SYMBOLS)
        problems.append(f"no chef can ever deliver a soup: {reach}, and no counter touches both rooms to pass "
                        "things over")
    return problems


def rule_problems(rows: Sequence[str]) -> list[str]:
    """Every break of ``Layout.from_grid``'s grid rules (empty: it parses). A ragged or empty grid is reported
    alone: its cells cannot be located."""
    rows = [str(row) for row in rows]
    if not rows or not rows[0]:
        return ["the grid is empty"]
    ragged = [y for y, row in enumerate(rows) if len(row) != len(rows[0])]
    if ragged:
        return [f"ragged grid: row {y} has {len(rows[y])} columns, row 0 has {len(rows[0])}" for y in ragged]
    return _symbol_problems(rows)


def grid_problems(rows: Sequence[str]) -> list[str]:
    """Every problem of the grid ``rows``: its grid rules, then reachability (an empty list: a playable kitchen)."""
    problems = rule_problems(rows)
    if problems and problems[0].startswith(("the grid is empty", "ragged grid")):
        return problems
    return problems + reachability_problems([str(row) for row in rows])


def check_kitchen(rows: Sequence[str], *, name: str) -> Layout:
    """The kitchen ``rows`` as a ``Layout`` called ``name``; ``Refused`` listing every problem otherwise."""
    problems = grid_problems(rows)
    if problems:
        raise Refused(f"kitchen {name!r}: " + "; ".join(problems))
    return Layout.from_grid([str(row) for row in rows], name=name)
