"""Kitchen layouts: overcooked_ai ASCII grids parsed into a frozen, validated ``Layout``.

Symbols (overcooked_ai's): ``X`` counter, ``O`` onion dispenser, ``D`` dish dispenser, ``P`` pot, ``S`` serving
location, ``1``/``2`` chef starts (floor), space floor. Coordinates are ``(x, y)`` with ``y`` growing downwards; the
flat cell index used by the batched simulator is ``y * width + x``.
"""

from __future__ import annotations

import textwrap
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from enum import IntEnum
from functools import cached_property

from core.errors import Refused
from core.sim.constants import DIRECTION_DELTAS


class Terrain(IntEnum):
    """Terrain codes of the batched simulator."""

    FLOOR = 0
    COUNTER = 1
    ONION_DISPENSER = 2
    DISH_DISPENSER = 3
    POT = 4
    SERVING = 5


TERRAIN_BY_SYMBOL = {
    " ": Terrain.FLOOR,
    "X": Terrain.COUNTER,
    "O": Terrain.ONION_DISPENSER,
    "D": Terrain.DISH_DISPENSER,
    "P": Terrain.POT,
    "S": Terrain.SERVING,
}
CHEF_SYMBOLS = ("1", "2")

Cell = tuple[int, int]


@dataclass(frozen=True)
class StartState:
    """One game's start state in the simulator's terms (flat cells, ``Obj``/``Direction`` codes), as tuples so a
    ``Layout`` holding it stays hashable; the fields mean what ``core.sim.state.State``'s do, without the batch."""

    pos: tuple[int, int]
    ori: tuple[int, int]
    held: tuple[int, int]
    objects: tuple[int, ...]
    pot_onions: tuple[int, ...]
    pot_tick: tuple[int, ...]


@dataclass(frozen=True)
class Layout:
    """A validated kitchen. Build it with ``Layout.from_grid`` or ``load_layout``; never mutate it."""

    name: str
    rows: tuple[str, ...]
    """The grid as given, chef digits included."""
    start_state: StartState | None = None
    """A start state other than the standard one (chefs on their grid starts facing north, nothing anywhere), e.g.
    a ``.layout`` file's ``start_state``; ``core.sim.state.initial_state`` builds it. Set by
    ``core.sim.interop.with_start_state``, which validates it."""

    @classmethod
    def from_grid(cls, grid: str | Iterable[str], *, name: str = "custom") -> Layout:
        """Parse and validate a grid given as one multi-line string or as a sequence of rows.

        A string is dedented and blank first/last lines are dropped; row contents are kept verbatim, so a
        trailing space is floor. Raises ``ValueError`` naming the row and column of the first problem.
        (A start state other than the standard one is added by ``core.sim.interop.with_start_state``.)
        """
        if isinstance(grid, str):
            lines = textwrap.dedent(grid).split("\n")
            while lines and not lines[0].strip():
                lines.pop(0)
            while lines and not lines[-1].strip():
                lines.pop()
        else:
            lines = [str(row) for row in grid]
        layout = cls(name=name, rows=tuple(lines))
        layout._validate()
        return layout

    # ------------------------------------------------------------------ validation

    def _validate(self) -> None:
        rows = self.rows
        if not rows:
            raise Refused(f"layout {self.name!r}: the grid is empty")
        width = len(rows[0])
        if width == 0:
            raise Refused(f"layout {self.name!r}: row 0 is empty")
        for y, row in enumerate(rows):
            if len(row) != width:
                raise Refused(
                    f"layout {self.name!r}: ragged grid: row {y} has {len(row)} columns, row 0 has {width} "
                    f"(first difference at row {y}, column {min(len(row), width)})"
                )
        chef_cells: dict[str, Cell] = {}
        for y, row in enumerate(rows):
            for x, symbol in enumerate(row):
                if symbol in CHEF_SYMBOLS:
                    if symbol in chef_cells:
                        raise Refused(
                            f"layout {self.name!r}: chef {symbol} appears twice (row {chef_cells[symbol][1]}, "
                            f"column {chef_cells[symbol][0]} and row {y}, column {x})"
                        )
                    chef_cells[symbol] = (x, y)
                elif symbol == "T":
                    raise Refused(
                        f"layout {self.name!r}: tomato dispenser 'T' at row {y}, column {x} is not supported "
                        "(batlab simulates onion-only soups)"
                    )
                elif symbol in "3456789":
                    raise Refused(
                        f"layout {self.name!r}: chef start {symbol!r} at row {y}, column {x}: batlab plays two chefs "
                        "('1' and '2')"
                    )
                elif symbol not in TERRAIN_BY_SYMBOL:
                    raise Refused(
                        f"layout {self.name!r}: unknown symbol {symbol!r} at row {y}, column {x} "
                        f"(allowed: 'X', 'O', 'D', 'P', 'S', '1', '2' and space)"
                    )
        for symbol in CHEF_SYMBOLS:
            if symbol not in chef_cells:
                raise Refused(f"layout {self.name!r}: missing chef start {symbol!r} (two chefs are required)")
        for symbol, what in (("P", "pot"), ("S", "serving location"), ("O", "onion dispenser"), ("D", "dish dispenser")):
            if not any(symbol in row for row in rows):
                raise Refused(f"layout {self.name!r}: no {what} ({symbol!r}) in the grid")
        height = len(rows)
        for y, row in enumerate(rows):
            for x, symbol in enumerate(row):
                on_border = x in (0, width - 1) or y in (0, height - 1)
                if on_border and (symbol == " " or symbol in CHEF_SYMBOLS):
                    raise Refused(
                        f"layout {self.name!r}: chef not enclosed: floor cell on the border at row {y}, column {x}"
                    )

    # ------------------------------------------------------------------ geometry

    @property
    def width(self) -> int:
        return len(self.rows[0])

    @property
    def height(self) -> int:
        return len(self.rows)

    @property
    def num_cells(self) -> int:
        return self.width * self.height

    @cached_property
    def terrain(self) -> tuple[str, ...]:
        """The grid with chef digits replaced by floor (overcooked_ai's ``terrain_mtx`` rows)."""
        table = str.maketrans({symbol: " " for symbol in CHEF_SYMBOLS})
        return tuple(row.translate(table) for row in self.rows)

    @cached_property
    def start_positions(self) -> tuple[Cell, Cell]:
        """Start cell of chef 0 (grid ``1``) and chef 1 (grid ``2``)."""
        found: dict[str, Cell] = {}
        for y, row in enumerate(self.rows):
            for x, symbol in enumerate(row):
                if symbol in CHEF_SYMBOLS:
                    found[symbol] = (x, y)
        return tuple(found[symbol] for symbol in CHEF_SYMBOLS)  # type: ignore[return-value]

    def symbol_at(self, cell: Cell) -> str:
        x, y = cell
        return self.terrain[y][x]

    def terrain_at(self, cell: Cell) -> Terrain:
        return TERRAIN_BY_SYMBOL[self.symbol_at(cell)]

    def in_bounds(self, cell: Cell) -> bool:
        x, y = cell
        return 0 <= x < self.width and 0 <= y < self.height

    def cell_index(self, cell: Cell) -> int:
        x, y = cell
        return y * self.width + x

    def cell_at(self, index: int) -> Cell:
        return (index % self.width, index // self.width)

    def cells_of(self, symbol: str) -> tuple[Cell, ...]:
        """Cells holding ``symbol`` in row-major order (overcooked_ai's ``terrain_pos_dict`` order)."""
        return tuple((x, y) for y, row in enumerate(self.terrain) for x, s in enumerate(row) if s == symbol)

    @cached_property
    def counters(self) -> tuple[Cell, ...]:
        return self.cells_of("X")

    @cached_property
    def pots(self) -> tuple[Cell, ...]:
        return self.cells_of("P")

    @cached_property
    def onion_dispensers(self) -> tuple[Cell, ...]:
        return self.cells_of("O")

    @cached_property
    def dish_dispensers(self) -> tuple[Cell, ...]:
        return self.cells_of("D")

    @cached_property
    def serving_locations(self) -> tuple[Cell, ...]:
        return self.cells_of("S")

    @cached_property
    def floor(self) -> tuple[Cell, ...]:
        return self.cells_of(" ")

    def neighbours(self, cell: Cell) -> tuple[Cell, ...]:
        x, y = cell
        return tuple((x + dx, y + dy) for dx, dy in DIRECTION_DELTAS if self.in_bounds((x + dx, y + dy)))

    def reachable_floor_from(self, start: Cell) -> frozenset[Cell]:
        """Floor cells a chef can walk to from ``start`` (ignoring the other chef)."""
        seen = {start}
        queue = deque([start])
        while queue:
            cell = queue.popleft()
            for nxt in self.neighbours(cell):
                if nxt not in seen and self.symbol_at(nxt) == " ":
                    seen.add(nxt)
                    queue.append(nxt)
        return frozenset(seen)

    @cached_property
    def reachable_floor(self) -> tuple[frozenset[Cell], ...]:
        """Per chef, the floor cells reachable from its start."""
        return tuple(self.reachable_floor_from(start) for start in self.start_positions)

    @cached_property
    def reachable_counters(self) -> tuple[Cell, ...]:
        """Counters next to a floor cell that some chef can reach from its start (the paper's feasible set)."""
        floor = frozenset().union(*self.reachable_floor)
        return tuple(c for c in self.counters if any(n in floor for n in self.neighbours(c)))

    @cached_property
    def reachable_pots(self) -> tuple[Cell, ...]:
        floor = frozenset().union(*self.reachable_floor)
        return tuple(c for c in self.pots if any(n in floor for n in self.neighbours(c)))

    def to_text(self) -> str:
        return "\n".join(self.rows)
