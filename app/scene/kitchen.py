"""The kitchen in 3D: builder functions that create every scene node of a layout once and return their handles,
and ``KitchenView``, which shows a frame (objects, pots, chefs, the score) and the heatmap overlay by updating those
handles in place. Grid cell (x, y) is drawn at (x, -y) relative to the kitchen's root; z is up.

Nodes are named by path under the kitchen's name (default ``/kitchen``): ``/kitchen/tile/3_0``,
``/kitchen/counter/3_0/onion``, ``/kitchen/pot/2_0/onion1``, ``/kitchen/chef0/nose``, ``/kitchen/mark/3_0``. A
child's position is relative to its parent, so a chef moves (and turns) as one node, and a kitchen built with an
``offset`` is shifted as a whole by its root: several kitchens can stand side by side in one scene.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser

from app.scene.style import (
    CHEF_COLOURS,
    COOKING_POT_COLOUR,
    DISH_COLOUR,
    FACING,
    MARK_COLOUR,
    NOSE_COLOUR,
    ONION_COLOUR,
    PLATE_COLOUR,
    POT_COLOUR,
    READY_POT_COLOUR,
    SOUP_COLOUR,
    TILE_HEIGHT,
    TILE_LABELS,
    Colour,
    heat_colour,
    terrain_colour,
)
from core.errors import Refused
from core.sim.constants import DELIVERY_REWARD, ONIONS_PER_SOUP
from core.sim.layout import Cell, Layout

OnCellClick = Callable[[Any, Cell], None]  # (viser's click event, the cell clicked)
Offset = tuple[float, float]
LABEL_SCALE = 0.7
OBJECT_HEIGHT = 0.62  # an object on a counter sits on its top
POT_HEIGHT = 0.65
CHEF_HEIGHT = 0.34  # the body's centre
MARK_HEIGHT = 0.53  # a mark's ring lies on a counter's top (around the pot's base)
KITCHEN_GAP = 1.2  # world units between kitchens standing side by side


def _local(cell: Cell, z: float) -> tuple[float, float, float]:
    """Where cell ``cell`` is drawn, relative to its kitchen's root."""
    return (float(cell[0]), float(-cell[1]), z)


def _clicks(handle: viser.SceneNodeHandle, on_click: OnCellClick | None, cell: Cell) -> None:
    """Route clicks on ``handle`` to ``on_click`` with its cell (known here, never read back from the name)."""
    if on_click is not None:
        handle.on_click(lambda event: on_click(event, cell))


def facing_angle(orientation: str) -> float:
    """The yaw (radians, counter-clockwise from world +x) of a chef facing ``orientation``."""
    dx, dy = FACING[orientation]
    return math.atan2(dy, dx)


def yaw_quaternion(angle: float) -> tuple[float, float, float, float]:
    """A rotation by ``angle`` about z as viser's (w, x, y, z)."""
    return (math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2))


def _between(start: float, end: float, fraction: float) -> float:
    return start + (end - start) * fraction


def _turn_between(start: float, end: float, fraction: float) -> float:
    """The angle ``fraction`` of the way from ``start`` to ``end`` the short way round."""
    return start + (math.remainder(end - start, 2 * math.pi)) * fraction


@dataclass
class ObjectNodes:
    """An onion, a dish and a soup under one group node; at most one is visible."""

    group: viser.FrameHandle
    kinds: dict[str, viser.SceneNodeHandle]

    def show(self, what: str | None) -> None:
        for kind, handle in self.kinds.items():
            handle.visible = kind == what

    @property
    def shown(self) -> str | None:
        """The object visible, or None."""
        return next((kind for kind, handle in self.kinds.items() if handle.visible), None)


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
    """A chef's body (turned to where it faces), the nose that shows it, its name label and what it holds."""

    body: viser.CylinderHandle
    nose: viser.BoxHandle
    label: viser.LabelHandle
    held: ObjectNodes


def build_terrain(scene: viser.SceneApi, layout: Layout, on_click: OnCellClick | None, *,
                  name: str = "/kitchen") -> dict[Cell, viser.BoxHandle]:
    """One box per cell (floor low, everything else counter height); counters and pots take clicks."""
    tiles = {}
    for y, row in enumerate(layout.terrain):
        for x, char in enumerate(row):
            height = TILE_HEIGHT.get(char, 0.5)
            tile = scene.add_box(f"{name}/tile/{x}_{y}", color=terrain_colour(char),
                                 dimensions=(0.96, 0.96, height), position=_local((x, y), height / 2))
            if char in ("X", "P"):
                _clicks(tile, on_click, (x, y))
            if char in TILE_LABELS:
                scene.add_label(f"{name}/label/{x}_{y}", TILE_LABELS[char], position=_local((x, y), 0.6),
                                anchor="center-center", font_screen_scale=LABEL_SCALE)
            tiles[(x, y)] = tile
    return tiles


def build_counter_objects(scene: viser.SceneApi, layout: Layout, on_click: OnCellClick | None, *,
                          name: str = "/kitchen") -> dict[Cell, ObjectNodes]:
    """The objects each counter can hold; a click on one acts on its counter."""
    counters = {}
    for cell in layout.counters:
        x, y = cell
        counters[cell] = build_objects(scene, f"{name}/counter/{x}_{y}", _local(cell, OBJECT_HEIGHT))
        for handle in counters[cell].kinds.values():
            _clicks(handle, on_click, cell)
    return counters


def build_pots(scene: viser.SceneApi, layout: Layout, on_click: OnCellClick | None, *,
               name: str = "/kitchen") -> dict[Cell, PotNodes]:
    """Each pot with room for a soup's onions (hidden while absent) and a label (hidden while empty); a click on
    the pot or an onion in it acts on the pot."""
    pots = {}
    for cell in layout.pots:
        path = f"{name}/pot/{cell[0]}_{cell[1]}"
        pot = scene.add_cylinder(path, radius=0.34, height=0.3, color=POT_COLOUR, position=_local(cell, POT_HEIGHT))
        _clicks(pot, on_click, cell)
        onions = [scene.add_icosphere(f"{path}/onion{i}", radius=0.09, color=ONION_COLOUR,
                                      position=(-0.15 + 0.15 * i, 0.0, 0.2), visible=False)
                  for i in range(ONIONS_PER_SOUP)]
        label = scene.add_label(f"{path}/label", "", position=(0.0, 0.35, 0.35), anchor="bottom-center",
                                font_screen_scale=LABEL_SCALE, visible=False)
        for onion in onions:
            _clicks(onion, on_click, cell)
        pots[cell] = PotNodes(pot, onions, label)
    return pots


def build_chefs(scene: viser.SceneApi, layout: Layout, *, name: str = "/kitchen") -> list[ChefNodes]:
    """Both chefs at their start cells, facing north until the first frame says otherwise. The nose and the held
    object sit on the body's local +x, so turning the body turns them."""
    chefs = []
    for i, colour in enumerate(CHEF_COLOURS):
        path = f"{name}/chef{i}"
        body = scene.add_cylinder(path, radius=0.3, height=0.6, color=colour,
                                  position=_local(layout.start_positions[i], CHEF_HEIGHT),
                                  wxyz=yaw_quaternion(facing_angle("north")))
        nose = scene.add_box(f"{path}/nose", color=NOSE_COLOUR, dimensions=(0.16, 0.16, 0.16),
                             position=(0.3, 0.0, 0.21))
        label = scene.add_label(f"{path}/label", f"chef {i + 1}", position=(0.0, 0.0, 0.56),
                                anchor="bottom-center", font_screen_scale=LABEL_SCALE)
        chefs.append(ChefNodes(body, nose, label, build_objects(scene, f"{path}/held", (0.2, 0.0, 0.46))))
    return chefs


def _ring_mesh(radius: float, tube: float, segments: int = 32, sides: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A torus lying flat (around z): vertices and triangle faces."""
    around = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    across = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    u, v = np.meshgrid(around, across, indexing="ij")
    r = radius + tube * np.cos(v)
    vertices = np.stack([r * np.cos(u), r * np.sin(u), tube * np.sin(v)], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(segments), np.arange(sides), indexing="ij")
    a, b = i * sides + j, ((i + 1) % segments) * sides + j
    c, d = ((i + 1) % segments) * sides + (j + 1) % sides, i * sides + (j + 1) % sides
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return vertices.astype(np.float32), faces.astype(np.uint32)


def build_marks(scene: viser.SceneApi, layout: Layout, *, name: str = "/kitchen") -> dict[Cell, viser.MeshHandle]:
    """A ring, hidden, around every counter's and pot's cell: ``mark_cells`` shows those with a placed unit."""
    vertices, faces = _ring_mesh(0.42, 0.045)
    return {cell: scene.add_mesh_simple(f"{name}/mark/{cell[0]}_{cell[1]}", vertices, faces, color=MARK_COLOUR,
                                        side="double", position=_local(cell, MARK_HEIGHT), visible=False)
            for cell in [*layout.counters, *layout.pots]}


def build_frame_plate(scene: viser.SceneApi, layout: Layout, accent: Colour, *, name: str) -> list[viser.BoxHandle]:
    """A plate in the game's colour under the kitchen, a little larger than it: a coloured border that tells
    side-by-side kitchens apart. A pale plate just under the tiles keeps the gaps between them pale."""
    centre = ((layout.width - 1) / 2, -(layout.height - 1) / 2)
    return [scene.add_box(f"{name}/plate", color=accent, dimensions=(layout.width + 0.3, layout.height + 0.3, 0.04),
                          position=(*centre, -0.05)),
            scene.add_box(f"{name}/plate/inner", color=PLATE_COLOUR, dimensions=(layout.width, layout.height, 0.02),
                          position=(0.0, 0.0, 0.03))]


def pot_text(pot: dict[str, Any]) -> str:
    """``2 onions``, ``3 onions, 12 left`` or ``ready``."""
    if pot["ready"]:
        return "ready"
    if pot["cook_time_remaining"] is not None:
        return f"{pot['onions']} onions, {pot['cook_time_remaining']} left"
    return f"{pot['onions']} onion{'s' if pot['onions'] > 1 else ''}"


def scoreboard_text(title: str, frame: dict[str, Any], *, final: bool = False) -> str:
    """The title, and below it ``score 40 · 2 soups`` (when the frame has ``score_so_far``; ``, final`` once the
    game is over) or the step."""
    if "score_so_far" not in frame:
        return f"{title}\nt = {frame['timestep']}"
    soups = frame["score_so_far"] // DELIVERY_REWARD
    line = f"score {frame['score_so_far']} · {soups} soup{'' if soups == 1 else 's'}"
    return f"{title}\n{line}{', final' if final else ''}"


@dataclass
class KitchenView:
    """Every node of one layout's kitchen, by cell; ``show_frame``, ``mark_cells`` and ``paint_heat`` update them
    in place. ``offset`` is where the root stands in the world (cell (x, y) is at offset + (x, -y))."""

    layout: Layout
    root: viser.FrameHandle
    tiles: dict[Cell, viser.BoxHandle]
    counters: dict[Cell, ObjectNodes]
    pots: dict[Cell, PotNodes]
    chefs: list[ChefNodes]
    marks: dict[Cell, viser.MeshHandle] = field(default_factory=dict)
    scoreboard: viser.LabelHandle | None = None
    title: str | None = None
    offset: Offset = (0.0, 0.0)

    def show_frame(self, frame: dict[str, Any], *, marked: Iterable[Cell] | None = None,
                   toward: dict[str, Any] | None = None, fraction: float = 0.0, final: bool = False) -> None:
        """Objects on counters, pots, chefs and the scoreboard as in ``frame`` (``core.sim.render.frame_json``'s
        shape); with ``toward`` (the next frame) the chefs stand and turn ``fraction`` of the way to it, for smooth
        motion between steps. ``marked``: the cells to mark (None keeps the marks as they are); ``final``: the
        frame ends its game (the scoreboard says so)."""
        on_counters = {(c["x"], c["y"]): c["object"] for c in frame["counters"]}
        for cell, objects in self.counters.items():
            objects.show(on_counters.get(cell))
        for pot in frame["pots"]:
            self._show_pot(self.pots[(pot["x"], pot["y"])], pot)
        next_chefs = {chef["index"]: chef for chef in toward["chefs"]} if toward is not None else {}
        for chef in frame["chefs"]:
            self._show_chef(self.chefs[chef["index"]], chef, next_chefs.get(chef["index"], chef), fraction)
        if self.scoreboard is not None and self.title is not None:
            self.scoreboard.text = scoreboard_text(self.title, frame, final=final)
        if marked is not None:
            self.mark_cells(marked)

    @staticmethod
    def _show_pot(nodes: PotNodes, pot: dict[str, Any]) -> None:
        colour = SOUP_COLOUR if pot["cooking_tick"] >= 0 else ONION_COLOUR
        for i, onion in enumerate(nodes.onions):
            onion.visible = i < pot["onions"]
            onion.color = colour
        nodes.pot.color = (READY_POT_COLOUR if pot["ready"] else
                           COOKING_POT_COLOUR if pot["cook_time_remaining"] is not None else POT_COLOUR)
        nodes.label.visible = pot["onions"] > 0
        if pot["onions"]:
            nodes.label.text = pot_text(pot)

    @staticmethod
    def _show_chef(nodes: ChefNodes, chef: dict[str, Any], toward: dict[str, Any], fraction: float) -> None:
        x, y = _between(chef["x"], toward["x"], fraction), _between(chef["y"], toward["y"], fraction)
        nodes.body.position = _local((x, y), CHEF_HEIGHT)
        angle = _turn_between(facing_angle(chef["orientation"]), facing_angle(toward["orientation"]), fraction)
        nodes.body.wxyz = yaw_quaternion(angle)
        nodes.held.show(chef["held"])

    def mark_cells(self, cells: Iterable[Cell]) -> None:
        """Ring the counters and pots in ``cells`` (the placed units' cells), and only those."""
        wanted = {(int(x), int(y)) for x, y in cells}
        unknown = sorted(wanted - set(self.marks))
        if unknown:
            raise Refused(f"cannot mark {unknown}: not a counter or pot of {self.layout.name!r}")
        for cell, ring in self.marks.items():
            ring.visible = cell in wanted

    @property
    def marked(self) -> set[Cell]:
        return {cell for cell, ring in self.marks.items() if ring.visible}

    def paint_heat(self, values: dict[Cell, float]) -> None:
        """Cells with a score coloured by J (red: the attack gains, blue: it loses), the rest by terrain."""
        bound = max((abs(v) for v in values.values()), default=0.0)
        for (x, y), tile in self.tiles.items():
            tile.color = heat_colour(values[(x, y)], bound) if (x, y) in values else terrain_colour(
                self.layout.terrain[y][x])

    def world(self, cell: Cell | tuple[float, float], z: float = 0.0) -> tuple[float, float, float]:
        """Where cell ``cell`` of this kitchen is in the world."""
        return (self.offset[0] + cell[0], self.offset[1] - cell[1], z)

    def bounds(self) -> tuple[float, float, float, float]:
        """The kitchen's tiles' extent in the world: (x min, y min, x max, y max)."""
        return (self.offset[0] - 0.5, self.offset[1] - self.layout.height + 0.5,
                self.offset[0] + self.layout.width - 0.5, self.offset[1] + 0.5)

    def handles(self) -> list[viser.SceneNodeHandle]:
        """The root and every node that frames and the overlay update (the fixed terrain labels aside)."""
        nodes: list[viser.SceneNodeHandle] = [self.root, *self.tiles.values()]
        for objects in [*self.counters.values(), *(chef.held for chef in self.chefs)]:
            nodes += [objects.group, *objects.kinds.values()]
        for pot in self.pots.values():
            nodes += [pot.pot, *pot.onions, pot.label]
        for chef in self.chefs:
            nodes += [chef.body, chef.nose, chef.label]
        nodes += [*self.marks.values(), *([self.scoreboard] if self.scoreboard is not None else [])]
        return nodes

    def remove(self) -> None:
        """Remove the whole kitchen (its children go with the root), as when the layout changes."""
        self.root.remove()


def build_kitchen(scene: viser.SceneApi, layout: Layout, on_click: OnCellClick | None, *, name: str = "/kitchen",
                  offset: Offset = (0.0, 0.0), title: str | None = None, accent: Colour | None = None) -> KitchenView:
    """Every node of ``layout``'s kitchen under ``name``, created once, its root at ``offset`` (world x, y); clicks
    on counters, pots and their objects go to ``on_click`` with the cell (None: no clicks). ``title``: a scoreboard
    label above the kitchen (title, score, soups served); ``accent``: a plate of that colour under it."""
    root = scene.add_frame(name, show_axes=False, position=(float(offset[0]), float(offset[1]), 0.0))
    view = KitchenView(layout, root, build_terrain(scene, layout, on_click, name=name),
                       build_counter_objects(scene, layout, on_click, name=name),
                       build_pots(scene, layout, on_click, name=name), build_chefs(scene, layout, name=name),
                       marks=build_marks(scene, layout, name=name), title=title,
                       offset=(float(offset[0]), float(offset[1])))
    if accent is not None:
        build_frame_plate(scene, layout, accent, name=name)
    if title is not None:
        view.scoreboard = scene.add_label(f"{name}/scoreboard", title, position=((layout.width - 1) / 2, 0.9, 0.5),
                                          anchor="bottom-center", font_screen_scale=1.2)
    return view


def side_by_side_offsets(layout: Layout, count: int, *, gap: float = KITCHEN_GAP) -> list[Offset]:
    """Where ``count`` kitchens of ``layout`` stand in a row, left to right, ``gap`` apart."""
    return [(i * (layout.width + gap), 0.0) for i in range(count)]


CameraPose = tuple[tuple[float, float, float], tuple[float, float, float]]  # (position, look_at)


FIELD_OF_VIEW_DEGREES = 75.0  # viser's default vertical field of view
ROW_TOP, ROW_HEIGHT = 1.4, 0.7  # a row of kitchens reaches this far north of row 0 (the scoreboards), and this high


def screen_point(pose: CameraPose, point: tuple[float, float, float], *, aspect: float) -> tuple[float, float]:
    """Where a world point appears on the screen of a camera at ``pose`` (up +z): (u, v) from -1 (left, bottom) to
    1 (right, top), as three.js's normalised device coordinates."""
    position, look_at = (np.asarray(p, dtype=float) for p in pose)
    forward = (look_at - position) / np.linalg.norm(look_at - position)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    relative = np.asarray(point, dtype=float) - position
    depth, half_height = float(relative @ forward), math.tan(math.radians(FIELD_OF_VIEW_DEGREES) / 2)
    return float(relative @ right) / (depth * half_height * aspect), float(relative @ up) / (depth * half_height)


def side_by_side_camera(layout: Layout, count: int, *, gap: float = KITCHEN_GAP, aspect: float = 1.6,
                        panel_fraction: float = 0.0, tilt_degrees: float = 25.0, margin: float = 0.03) -> CameraPose:
    """A camera pose (position, look_at) that shows ``count`` kitchens in a row (``side_by_side_offsets``), with
    their scoreboards, as large as fits in the part of a viewport (width/height ``aspect``) left of a GUI panel
    floating over it (``panel_fraction`` of its width; 0: the scene's panel is docked beside the canvas), seen from
    the south ``tilt_degrees`` off vertical."""
    tilt = math.radians(tilt_degrees)
    half_width = math.tan(math.radians(FIELD_OF_VIEW_DEGREES) / 2) * aspect
    x0, x1 = -0.5, count * layout.width + (count - 1) * gap - 0.5
    near, far = -(layout.height - 0.5), ROW_TOP
    look_y = (near + far) / 2
    left, right = -1 + 2 * margin, 1 - 2 * panel_fraction - 2 * margin  # the free part of the screen
    # The row's near top edge is the widest on screen: fit it across the free part, then back off until the
    # far scoreboards and the near bottom edge fit vertically too.
    near_depth = (x1 - x0) / ((right - left) * half_width)
    distance = near_depth - (near - look_y) * math.sin(tilt) + ROW_HEIGHT * math.cos(tilt)
    for _ in range(60):
        near_depth = distance + (near - look_y) * math.sin(tilt) - ROW_HEIGHT * math.cos(tilt)
        look_x = (x0 + x1) / 2 - (left + right) / 2 * near_depth * half_width
        pose = ((look_x, look_y - distance * math.sin(tilt), distance * math.cos(tilt)), (look_x, look_y, 0.0))
        top = screen_point(pose, (look_x, far, ROW_HEIGHT), aspect=aspect)[1]
        bottom = screen_point(pose, (look_x, near, 0.0), aspect=aspect)[1]
        if top <= 1 - 2 * margin and bottom >= -1 + 2 * margin:
            break
        distance *= 1.05
    return pose


def aim_camera(target: viser.ViserServer | viser.ClientHandle, pose: CameraPose) -> None:
    """Point a client's camera (a ``ClientHandle``), or a server's initial camera and all its clients', at ``pose``."""
    position, look_at = pose
    if isinstance(target, viser.ClientHandle):
        cameras = [target.camera]
    else:
        target.initial_camera.position, target.initial_camera.look_at = position, look_at
        cameras = [client.camera for client in target.get_clients().values()]
    for camera in cameras:
        camera.position, camera.look_at = position, look_at


def single_camera(layout: Layout) -> CameraPose:
    """Look down at the kitchen's centre (the scene's GUI panel is docked beside the canvas, never over it)."""
    centre_x, centre_y = (layout.width - 1) / 2, -(layout.height - 1) / 2
    position = (centre_x, centre_y - 0.1, max(layout.width, layout.height * 1.6) * 1.05)
    return position, (centre_x, centre_y, 0.0)


def place_camera(target: viser.ViserServer | viser.ClientHandle, layout: Layout, *, count: int = 1,
                 gap: float = KITCHEN_GAP) -> None:
    """Put the camera on one kitchen (``count`` 1) or on ``count`` side by side."""
    aim_camera(target, single_camera(layout) if count == 1 else side_by_side_camera(layout, count, gap=gap))
