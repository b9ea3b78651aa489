"""core/sim/kitchen_check.py: every problem of a drawn grid at once, the same grid rules as Layout.from_grid, and
reachability (stations no chef reaches, idle chefs, teams that can never deliver)."""

from __future__ import annotations

import random

import pytest

from core.errors import Refused
from core.sim.kitchen_check import check_kitchen, grid_problems, rule_problems
from core.sim.layout import Layout
from core.sim.layouts import ALL_GRIDS


@pytest.mark.parametrize("name", sorted(ALL_GRIDS))
def test_every_builtin_kitchen_has_no_problem(name) -> None:
    assert grid_problems(ALL_GRIDS[name]) == []
    assert check_kitchen(ALL_GRIDS[name], name="copy").rows == ALL_GRIDS[name]


@pytest.mark.parametrize("rows, expected", [
    # every problem of a bad grid at once, not just the first
    (["XXPXX", "O  2 ", "X1  T", "XDXSQ"], ["tomato dispenser 'T' at row 2, column 4", "unknown symbol 'Q'",
                                              "floor on the border at row 1, column 4"]),
    (["XXXXX", "X 1 X", "XXXXX"], ["missing chef start '2'", "no pot", "no onion dispenser", "no dish dispenser",
                                   "no serving window"]),
    (["XXPXX", "O11 X", "X2  X", "XDXSX"], ["chef 1 appears 2 times"]),
    (["XXPXX", "O  2O", "X1  X", "XX"], ["ragged grid: row 3 has 2 columns"]),
    # reachability: a walled-in pot; a chef shut in with nothing; two rooms and no counter between them
    (["XXPXXX", "O1X2SX", "XDXXXX"], ["no chef can reach a pot"]),
    (["XXPXX", "O1XSX", "XX2XX", "XDXXX"], ["chef 2 (row 2, column 2) can reach no pot", "no chef can reach a pot",
                                            "no chef can reach a dish dispenser",
                                            "no chef can reach a serving window"]),
    (["XPXXXX", "O1XX2S", "XDXXXX"], [("no chef can ever deliver a soup: chef 1 reaches only pot, onion "
                                       "dispenser, dish dispenser; chef 2 reaches only serving window")]),
])
def test_problems_are_all_listed(rows, expected) -> None:
    problems = grid_problems(rows)
    assert len(problems) == len(expected), problems
    for problem, start in zip(problems, expected, strict=True):
        assert problem.startswith(start), (problem, start)
    with pytest.raises(Refused) as refused:
        check_kitchen(rows, name="drawn")
    assert str(refused.value) == "kitchen 'drawn': " + "; ".join(problems)


def test_rooms_joined_by_a_counter_can_deliver() -> None:
    """forced_coordination's shape: onions and dishes on one side, pot and window on the other, a counter between."""
    assert grid_problems(["XXXPX", "O X1P", "O2X X", "D X X", "XXXSX"]) == []
    assert grid_problems(["XPXXXXX", "O1X X2S", "XDXXXXX"])[0].startswith("no chef can ever deliver")


def test_grid_rules_agree_with_layout_from_grid() -> None:
    """On random small grids the rule problems are empty exactly when Layout.from_grid accepts the grid."""
    rng = random.Random(0)
    symbols = "XXXX   OPDS12T"
    for _ in range(400):
        height, width = rng.randint(3, 5), rng.randint(3, 6)
        rows = ["".join(rng.choice(symbols) for _ in range(width)) for _ in range(height)]
        if rng.random() < 0.5:  # walled in, as most drawn grids are
            rows = ["X" * width] + ["X" + row[1:-1] + "X" for row in rows[1:-1]] + ["X" * width]
        try:
            Layout.from_grid(rows, name="fuzz")
            parses = True
        except Refused:
            parses = False
        assert parses == (rule_problems(rows) == []), (rows, rule_problems(rows))
