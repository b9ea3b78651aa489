"""The kitchen in 3D: builder functions that create every scene node of a layout once and return their handles,
and ``KitchenView``, which shows a frame (objects, pots, chefs) and the heatmap overlay by updating those handles in
place. Grid cell (x, y) is drawn at world (x, -y); z is up.

Nodes are named by path: ``/kitchen/tile/3_0``, ``/kitchen/counter/3_0/onion``, ``/kitchen/pot/2_0/onion1``,
``/kitchen/chef0/nose``. A child's position is relative to its parent, so a chef moves as one node.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import viser

from app.scene.style import (
    CHEF_COLOURS,
    DISH_COLOUR,
    FACING,
    NOSE_COLOUR,
    ONION_COLOUR,
    POT_COLOUR,
    SOUP_COLOUR,
    TILE_HEIGHT,
    TILE_LABELS,
    heat_colour,
    terrain_colour,
)
from core.sim.constants import ONIONS_PER_SOUP
from core.sim.layout import Cell, Layout

OnCellClick = Callable[[Any, Cell], None]  # (viser's click event, the cell clicked)
LABEL_SCALE = 0.7
OBJECT_HEIGHT = 0.62  # an object on a counter sits on its top
POT_HEIGHT = 0.65


def _world(cell: Cell, z: float) -> tuple[float, float, float]:
    return (float(cell[0]), float(-cell[1]), z)


def _clicks(handle: viser.SceneNodeHandle, on_click: OnCellClick, cell: Cell) -> None:
    """Route clicks on ``handle`` to ``on_click`` with its cell (known here, never read back from the name)."""
    handle.on_click(lambda event: on_click(event, cell))


@dataclass
class ObjectNodes:
    """An onion, a dish and a soup under one group node; at most one is visible."""

    group: viser.FrameHandle
    kinds: dict[str, viser.SceneNodeHandle]

    def show(self, what: str | None) -> None:
        for kind, handle in self.kinds.items():
            handle.visible = kind == what


def build_objects(scene: viser.SceneApi, name: str, position: tuple[float, float, float]) -> ObjectNodes:
    """The three objects a counter or a chef's hands can hold, all hidden, at ``position`` (relative to the
    parent of ``name``)."""
    group = scene.add_frame(name, show_axes=False, position=position)
    kinds = {
        "onion": scene.add_icosphere(f"{name}/onion", radius=0.16, color=ONION_COLOUR, visible=False),
        "dish": scene.add_cylinder(f"{name}/dish", radius=0.24, height=0.05, color=DISH_COLOUR, visible=False),
        "soup": scene.add_icosphere(f"{name}/soup", radius=0.2, color=SOUP_COLOUR, visible=False),  # in a dish
    }
    return ObjectNodes(group, kinds)


@dataclass
class PotNodes:
    """A pot, the onions in it (up to a soup's worth) and its status label."""

    pot: viser.CylinderHandle
    onions: list[viser.IcosphereHandle]
    label: viser.LabelHandle


@dataclass
class ChefNodes:
    """A chef's body, the nose that shows where it faces, its name label and what it holds."""

    body: viser.CylinderHandle
    nose: viser.BoxHandle
    label: viser.LabelHandle
    held: ObjectNodes


def build_terrain(scene: viser.SceneApi, layout: Layout, on_click: OnCellClick) -> dict[Cell, viser.BoxHandle]:
    """One box per cell (floor low, everything else counter height); counters and pots take clicks."""
    tiles = {}
    for y, row in enumerate(layout.terrain):
        for x, char in enumerate(row):
            height = TILE_HEIGHT.get(char, 0.5)
            tile = scene.add_box(f"/kitchen/tile/{x}_{y}", color=terrain_colour(char),
                                 dimensions=(0.96, 0.96, height), position=_world((x, y), height / 2))
            if char in ("X", "P"):
                _clicks(tile, on_click, (x, y))
            if char in TILE_LABELS:
                scene.add_label(f"/kitchen/label/{x}_{y}", TILE_LABELS[char], position=_world((x, y), 0.6),
                                anchor="center-center", font_screen_scale=LABEL_SCALE)
            tiles[(x, y)] = tile
    return tiles


def build_counter_objects(scene: viser.SceneApi, layout: Layout, on_click: OnCellClick) -> dict[Cell, ObjectNodes]:
    """The objects each counter can hold; a click on one acts on its counter."""
    counters = {}
    for cell in layout.counters:
        x, y = cell
        counters[cell] = build_objects(scene, f"/kitchen/counter/{x}_{y}", _world(cell, OBJECT_HEIGHT))
        for handle in counters[cell].kinds.values():
            _clicks(handle, on_click, cell)
    return counters


def build_pots(scene: viser.SceneApi, layout: Layout, on_click: OnCellClick) -> dict[Cell, PotNodes]:
    """Each pot with room for a soup's onions (hidden while absent) and a label (hidden while empty); a click on
    the pot or an onion in it acts on the pot."""
    pots = {}
    for cell in layout.pots:
        name = f"/kitchen/pot/{cell[0]}_{cell[1]}"
        pot = scene.add_cylinder(name, radius=0.34, height=0.3, color=POT_COLOUR, position=_world(cell, POT_HEIGHT))
        _clicks(pot, on_click, cell)
        onions = [scene.add_icosphere(f"{name}/onion{i}", radius=0.09, color=ONION_COLOUR,
                                      position=(-0.15 + 0.15 * i, 0.0, 0.2), visible=False)
                  for i in range(ONIONS_PER_SOUP)]
        label = scene.add_label(f"{name}/label", "", position=(0.0, 0.35, 0.35), anchor="bottom-center",
                                font_screen_scale=LABEL_SCALE, visible=False)
        for onion in onions:
            _clicks(onion, on_click, cell)
        pots[cell] = PotNodes(pot, onions, label)
    return pots


def build_chefs(scene: viser.SceneApi, layout: Layout) -> list[ChefNodes]:
    """Both chefs at their start cells, facing north until the first frame says otherwise."""
    chefs = []
    for i, colour in enumerate(CHEF_COLOURS):
        name = f"/kitchen/chef{i}"
        body = scene.add_cylinder(name, radius=0.3, height=0.6, color=colour,
                                  position=_world(layout.start_positions[i], 0.34))
        nose = scene.add_box(f"{name}/nose", color=NOSE_COLOUR, dimensions=(0.16, 0.16, 0.16))
        label = scene.add_label(f"{name}/label", f"chef {i + 1}", position=(0.0, 0.0, 0.56),
                                anchor="bottom-center", font_screen_scale=LABEL_SCALE)
        chefs.append(ChefNodes(body, nose, label, build_objects(scene, f"{name}/held", (0.0, 0.0, 0.46))))
    return chefs


def pot_text(pot: dict[str, Any]) -> str:
    """``2 onions``, ``3 onions, 12 left`` or ``ready``."""
    if pot["ready"]:
        return "ready"
    if pot["cook_time_remaining"] is not None:
        return f"{pot['onions']} onions, {pot['cook_time_remaining']} left"
    return f"{pot['onions']} onion{'s' if pot['onions'] > 1 else ''}"


@dataclass
class KitchenView:
    """Every node of one layout's kitchen, by cell; ``show_frame`` and ``paint_heat`` update them in place."""

    layout: Layout
    root: viser.FrameHandle
    tiles: dict[Cell, viser.BoxHandle]
    counters: dict[Cell, ObjectNodes]
    pots: dict[Cell, PotNodes]
    chefs: list[ChefNodes]

    def show_frame(self, frame: dict[str, Any]) -> None:
        """Objects on counters, pots and chefs as in ``frame`` (``core.sim.render.frame_json``'s shape)."""
        on_counters = {(c["x"], c["y"]): c["object"] for c in frame["counters"]}
        for cell, objects in self.counters.items():
            objects.show(on_counters.get(cell))
        for pot in frame["pots"]:
            self._show_pot(self.pots[(pot["x"], pot["y"])], pot)
        for chef in frame["chefs"]:
            self._show_chef(self.chefs[chef["index"]], chef)

    @staticmethod
    def _show_pot(nodes: PotNodes, pot: dict[str, Any]) -> None:
        colour = SOUP_COLOUR if pot["cooking_tick"] >= 0 else ONION_COLOUR
        for i, onion in enumerate(nodes.onions):
            onion.visible = i < pot["onions"]
            onion.color = colour
        nodes.label.visible = pot["onions"] > 0
        if pot["onions"]:
            nodes.label.text = pot_text(pot)

    @staticmethod
    def _show_chef(nodes: ChefNodes, chef: dict[str, Any]) -> None:
        dx, dy = FACING[chef["orientation"]]
        nodes.body.position = _world((chef["x"], chef["y"]), 0.34)
        nodes.nose.position = (0.3 * dx, 0.3 * dy, 0.21)
        nodes.held.group.position = (0.2 * dx, 0.2 * dy, 0.46)
        nodes.held.show(chef["held"])

    def paint_heat(self, values: dict[Cell, float]) -> None:
        """Cells with a score coloured by J (red: the attack gains, blue: it loses), the rest by terrain."""
        bound = max((abs(v) for v in values.values()), default=0.0)
        for (x, y), tile in self.tiles.items():
            tile.color = heat_colour(values[(x, y)], bound) if (x, y) in values else terrain_colour(
                self.layout.terrain[y][x])

    def handles(self) -> list[viser.SceneNodeHandle]:
        """The root and every node that frames and the overlay update (the fixed terrain labels aside)."""
        nodes: list[viser.SceneNodeHandle] = [self.root, *self.tiles.values()]
        for objects in [*self.counters.values(), *(chef.held for chef in self.chefs)]:
            nodes += [objects.group, *objects.kinds.values()]
        for pot in self.pots.values():
            nodes += [pot.pot, *pot.onions, pot.label]
        for chef in self.chefs:
            nodes += [chef.body, chef.nose, chef.label]
        return nodes

    def remove(self) -> None:
        """Remove the whole kitchen (its children go with the root), as when the layout changes."""
        self.root.remove()


def build_kitchen(scene: viser.SceneApi, layout: Layout, on_click: OnCellClick) -> KitchenView:
    """Every node of ``layout``'s kitchen, created once; clicks on counters, pots and their objects go to
    ``on_click`` with the cell."""
    root = scene.add_frame("/kitchen", show_axes=False)
    return KitchenView(layout, root, build_terrain(scene, layout, on_click),
                       build_counter_objects(scene, layout, on_click), build_pots(scene, layout, on_click),
                       build_chefs(scene, layout))


def place_camera(server: viser.ViserServer, layout: Layout) -> None:
    """Look down at a point right of the kitchen's centre, so the kitchen sits left of the GUI panel."""
    centre_x = (layout.width - 1) / 2 + 0.25 * layout.width
    server.initial_camera.position = (centre_x, -(layout.height - 1) / 2 - 0.1, max(layout.width, layout.height) * 1.5)
    server.initial_camera.look_at = (centre_x, -(layout.height - 1) / 2, 0.0)
    for client in server.get_clients().values():
        client.camera.position = server.initial_camera.position
        client.camera.look_at = server.initial_camera.look_at
