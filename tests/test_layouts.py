"""Layout parsing and validation: the built-in grids, and clear errors naming the row and column."""

from __future__ import annotations

import pytest

from core.sim.layout import Layout
from core.sim.layouts import CLASSIC_LAYOUTS, LAYOUT_NAMES, PAPER_LAYOUTS, load_layout

pytest.importorskip("overcooked")


def test_ten_layouts_with_the_paper_six() -> None:
    assert len(LAYOUT_NAMES) == 10
    assert PAPER_LAYOUTS == ("coordination_ring", "cross", "double_rings", "double_counters", "matrix", "clear_divider")


@pytest.mark.parametrize("name", CLASSIC_LAYOUTS)
def test_classic_grids_equal_overcooked_ai_layout_files(name: str) -> None:
    from overcooked.mdp.overcooked_mdp import OvercookedGridworld

    reference = OvercookedGridworld.from_layout_name(name)
    layout = load_layout(name)
    assert [list(row) for row in layout.terrain] == [list(row) for row in reference.terrain_mtx]
    assert list(layout.start_positions) == list(reference.start_player_positions)


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_parsed_geometry_matches_reference(name: str) -> None:
    from tests.reference import reference_mdp

    layout = load_layout(name)
    mdp = reference_mdp(layout)
    assert list(layout.counters) == mdp.get_counter_locations()
    assert list(layout.pots) == mdp.get_pot_locations()
    assert list(layout.onion_dispensers) == mdp.get_onion_dispenser_locations()
    assert list(layout.dish_dispensers) == mdp.get_dish_dispenser_locations()
    assert list(layout.serving_locations) == mdp.get_serving_locations()
    assert (layout.width, layout.height) == mdp.shape


def test_from_grid_accepts_a_multiline_string() -> None:
    layout = Layout.from_grid(
        """
        XXPXX
        O  2O
        X1  X
        XDXSX
        """,
        name="mine",
    )
    assert layout.rows == load_layout("cramped_room").rows and layout.name == "mine"
    assert layout.start_positions == ((1, 2), (3, 1))
    assert layout.cell_at(layout.cell_index((3, 2))) == (3, 2)


def test_reachable_counters_exclude_corners_and_walls() -> None:
    ring = load_layout("coordination_ring")
    assert (0, 0) not in ring.reachable_counters  # a corner no chef can stand next to
    assert (2, 2) in ring.reachable_counters  # the island in the middle of the ring
    assert set(ring.reachable_counters) <= set(ring.counters)
    divider = load_layout("clear_divider")
    # each chef reaches only its own side; the divider column is reachable from both sides
    assert divider.reachable_floor[0].isdisjoint(divider.reachable_floor[1])
    assert (4, 2) in divider.reachable_counters


def test_unknown_layout_name_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match="unknown layout 'kitchen'.*coordination_ring"):
        load_layout("kitchen")


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        ((), "empty"),
        (("XXPXX", "O  2O", "X1 X", "XDXSX"), r"ragged grid: row 2 has 4 columns.*row 2, column 4"),
        (("XXPXX", "O  2O", "X1 QX", "XDXSX"), r"unknown symbol 'Q' at row 2, column 3"),
        (("XXPXX", "O   O", "X1  X", "XDXSX"), r"missing chef start '2'"),
        (("XXPXX", "O 22O", "X1  X", "XDXSX"), r"chef 2 appears twice"),
        (("XXXXX", "O  2O", "X1  X", "XDXSX"), r"no pot"),
        (("XXPXX", "O  2O", "X1  X", "XDXXX"), r"no serving location"),
        (("XXPXX", "X  2X", "X1  X", "XDXSX"), r"no onion dispenser"),
        (("XXPXX", "O  2O", "X1  X", "XXXSX"), r"no dish dispenser"),
        (("XXPXX", "O  2O", "X1   ", "XDXSX"), r"not enclosed.*row 2, column 4"),
        (("XXPXX", "O  2O", "X1  T", "XDXSX"), r"tomato dispenser 'T' at row 2, column 4"),
    ],
)
def test_malformed_grids_raise_value_error_with_location(rows, message) -> None:
    with pytest.raises(ValueError, match=message):
        Layout.from_grid(rows, name="bad")


def test_layout_is_frozen() -> None:
    layout = load_layout("cross")
    with pytest.raises(AttributeError):
        layout.name = "other"  # type: ignore[misc]
