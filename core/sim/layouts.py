"""The built-in layouts: five classic overcooked_ai layouts and the paper's six (five reconstructed).

The classic grids are those of overcooked_ai's layout files. The paper (Wang & Liu) shows its layouts only as images;
``coordination_ring`` is the classic one, and ``cross``, ``double_rings``, ``double_counters``, ``matrix`` and
``clear_divider`` are batlab's reconstructions named after the paper's layouts, so scores on them are only indicative
of the paper's.
"""

from __future__ import annotations

from functools import lru_cache

from core.errors import Refused
from core.sim.layout import Layout

CLASSIC_GRIDS: dict[str, tuple[str, ...]] = {
    "cramped_room": (
        "XXPXX",
        "O  2O",
        "X1  X",
        "XDXSX",
    ),
    "asymmetric_advantages": (
        "XXXXXXXXX",
        "O XSXOX S",
        "X   P 1 X",
        "X2  P   X",
        "XXXDXDXXX",
    ),
    "coordination_ring": (
        "XXXPX",
        "X 1 P",
        "D2X X",
        "O   X",
        "XOSXX",
    ),
    "forced_coordination": (
        "XXXPX",
        "O X1P",
        "O2X X",
        "D X X",
        "XXXSX",
    ),
    "counter_circuit_o_1order": (
        "XXXPPXXX",
        "X  2   X",
        "D XXXX S",
        "X  1   X",
        "XXXOOXXX",
    ),
}

PAPER_GRIDS: dict[str, tuple[str, ...]] = {
    "coordination_ring": CLASSIC_GRIDS["coordination_ring"],
    "cross": (
        "XXXPXXX",
        "XXX XXX",
        "XX 1 XX",
        "O     P",
        "XX 2 XX",
        "XXX SXX",
        "XXXDXXX",
    ),
    "double_rings": (
        "XXXPXPXXX",
        "X 1   2 X",
        "D XX XX S",
        "X       X",
        "XXOXXXOXX",
    ),
    "double_counters": (
        "XXXPPXXX",
        "X  1   X",
        "D XXXX S",
        "X      X",
        "X XXXX X",
        "X  2   X",
        "XXXOOXXX",
    ),
    "matrix": (
        "XXXPXPXXX",
        "X 1     X",
        "O X X X D",
        "X       X",
        "D X X X O",
        "X     2 X",
        "XXXSXSXXX",
    ),
    "clear_divider": (
        "XXPXXXPXX",
        "O 1 X 2 O",
        "X   X   X",
        "D   X   D",
        "XXSXXXSXX",
    ),
}

PAPER_LAYOUTS: tuple[str, ...] = tuple(PAPER_GRIDS)
CLASSIC_LAYOUTS: tuple[str, ...] = tuple(CLASSIC_GRIDS)
RECONSTRUCTED_LAYOUTS: frozenset[str] = frozenset(PAPER_LAYOUTS) - frozenset(CLASSIC_LAYOUTS)
ALL_GRIDS: dict[str, tuple[str, ...]] = {**CLASSIC_GRIDS, **PAPER_GRIDS}
LAYOUT_NAMES: tuple[str, ...] = tuple(ALL_GRIDS)


@lru_cache(maxsize=None)
def load_layout(name: str) -> Layout:
    """The built-in layout called ``name``; ``ValueError`` listing the known names otherwise."""
    if name not in ALL_GRIDS:
        raise Refused(f"unknown layout {name!r}; known layouts: {', '.join(LAYOUT_NAMES)}")
    return Layout.from_grid(ALL_GRIDS[name], name=name)


def describe_layout(name: str) -> str:
    """One line of provenance for a built-in layout."""
    if name in RECONSTRUCTED_LAYOUTS:
        return "paper layout (batlab reconstruction; the paper's grid is not public)"
    if name in PAPER_LAYOUTS:
        return "paper layout and classic overcooked_ai layout"
    return "classic overcooked_ai layout"
