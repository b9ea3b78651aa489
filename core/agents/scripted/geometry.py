"""The scripted pair's per-layout tables: pose moves, floor regions and BFS distances to every target."""

from __future__ import annotations

from collections import deque

from core.sim.constants import DIRECTION_DELTAS, Action, Obj
from core.sim.layout import Layout, Terrain

INF = 10**9  # distance of an unreachable pose or target
NUM_DIRECTIONS = len(DIRECTION_DELTAS)
MOVE_ACTIONS: tuple[int, ...] = tuple(range(NUM_DIRECTIONS))  # NORTH, SOUTH, EAST, WEST share the Direction codes
STAY = int(Action.STAY)
INTERACT = int(Action.INTERACT)
EMPTY, ONION, DISH, SOUP = int(Obj.EMPTY), int(Obj.ONION), int(Obj.DISH), int(Obj.SOUP)


class Geometry:
    """Per-layout lookup tables: pose moves, floor regions and BFS distances to every target's interaction poses.

    A pose is ``cell * 4 + direction``. Moving toward a non-floor cell only turns the chef, so a target (any
    non-floor cell next to floor) is reached by standing on a floor neighbour facing it; those are its
    *interaction poses*.
    """

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self.width = layout.width
        n = layout.num_cells
        self.num_cells = n
        self.terrain: list[Terrain] = [layout.terrain_at(layout.cell_at(i)) for i in range(n)]
        self.is_floor: list[bool] = [t == Terrain.FLOOR for t in self.terrain]
        # step_cell[c][d]: the cell a move in direction d leads to (c itself when the way is not floor).
        self.step_cell: list[list[int]] = [[c] * NUM_DIRECTIONS for c in range(n)]
        self.facing: list[list[int]] = [[-1] * NUM_DIRECTIONS for _ in range(n)]
        for c in range(n):
            x, y = layout.cell_at(c)
            for d, (dx, dy) in enumerate(DIRECTION_DELTAS):
                if layout.in_bounds((x + dx, y + dy)):
                    j = layout.cell_index((x + dx, y + dy))
                    self.facing[c][d] = j
                    if self.is_floor[j]:
                        self.step_cell[c][d] = j
        self.region: list[int] = self._label_regions()
        self.region_cells: dict[int, frozenset[int]] = {}
        for c, r in enumerate(self.region):
            if r >= 0:
                self.region_cells[r] = self.region_cells.get(r, frozenset()) | {c}
        self.access: dict[int, list[int]] = {}
        for c in range(n):
            if self.is_floor[c]:
                for d in range(NUM_DIRECTIONS):
                    t = self.facing[c][d]
                    if t >= 0 and not self.is_floor[t]:
                        self.access.setdefault(t, []).append(c * NUM_DIRECTIONS + d)
        self.access_set: dict[int, frozenset[int]] = {t: frozenset(p) for t, p in self.access.items()}
        self.target_regions: dict[int, frozenset[int]] = {
            t: frozenset(self.region[p // NUM_DIRECTIONS] for p in poses) for t, poses in self.access.items()
        }
        self.dist_to: dict[int, list[int]] = {t: self._distances_to(poses) for t, poses in self.access.items()}
        # between[r][s][t]: steps from interacting at s to facing t, for a chef in floor region r.
        regions = sorted({r for r in self.region if r >= 0})
        self.between: dict[int, dict[int, dict[int, int]]] = {}
        for r in regions:
            table: dict[int, dict[int, int]] = {}
            for s, poses in self.access.items():
                own = [p for p in poses if self.region[p // NUM_DIRECTIONS] == r]
                table[s] = {t: min((dist[p] for p in own), default=INF) for t, dist in self.dist_to.items()}
            self.between[r] = table
        self.pots = [layout.cell_index(c) for c in layout.pots]
        self.onion_dispensers = [layout.cell_index(c) for c in layout.onion_dispensers]
        self.dish_dispensers = [layout.cell_index(c) for c in layout.dish_dispensers]
        self.serving = [layout.cell_index(c) for c in layout.serving_locations]
        # Only targets some chef can reach matter to the planner.
        chef_regions = {self.region[layout.cell_index(c)] for c in layout.start_positions}
        self.pots = [p for p in self.pots if self.target_regions.get(p, frozenset()) & chef_regions]
        self.counters = [
            k
            for k in (layout.cell_index(c) for c in layout.counters)
            if self.target_regions.get(k, frozenset()) & chef_regions
        ]

    def _label_regions(self) -> list[int]:
        """Connected floor components (-1 off the floor): chefs never leave the one they start in."""
        region = [-1] * self.num_cells
        label = 0
        for start in range(self.num_cells):
            if not self.is_floor[start] or region[start] >= 0:
                continue
            region[start] = label
            queue = deque([start])
            while queue:
                c = queue.popleft()
                for nxt in self.step_cell[c]:
                    if region[nxt] < 0:
                        region[nxt] = label
                        queue.append(nxt)
            label += 1
        return region

    def _distances_to(self, goals: list[int]) -> list[int]:
        """Fewest actions from every pose to any of ``goals`` (a reverse BFS over pose moves)."""
        dist = [INF] * (self.num_cells * NUM_DIRECTIONS)
        queue = deque(goals)
        for g in goals:
            dist[g] = 0
        # Reverse edges are found on the fly: predecessors of pose (c, a) are the poses (c', *) whose move a
        # leads to c, i.e. c itself (a turn or a blocked move) and the floor neighbour behind c.
        while queue:
            pose = queue.popleft()
            c, a = divmod(pose, NUM_DIRECTIONS)
            nd = dist[pose] + 1
            for prev in self._predecessor_cells(c, a):
                for d in range(NUM_DIRECTIONS):
                    p = prev * NUM_DIRECTIONS + d
                    if dist[p] == INF:
                        dist[p] = nd
                        queue.append(p)
        return dist

    def _predecessor_cells(self, c: int, a: int) -> list[int]:
        cells = []
        if self.step_cell[c][a] == c:  # moving in direction a from c stays on c (turning toward a non-floor cell)
            cells.append(c)
        back = self.facing[c][opposite(a)]
        if back >= 0 and self.is_floor[back] and self.step_cell[back][a] == c:
            cells.append(back)
        return cells

    def pose_after(self, pose: int, action: int) -> int:
        """The pose a move leads to (moving toward a non-floor cell only turns the chef)."""
        return self.step_cell[pose // NUM_DIRECTIONS][action] * NUM_DIRECTIONS + action

    def cell_distance(self, target: int, cell: int) -> int:
        """Fewest actions from ``cell``, facing any way, to face ``target``."""
        dist = self.dist_to[target]
        return min(dist[cell * NUM_DIRECTIONS + d] for d in range(NUM_DIRECTIONS))

    def manhattan(self, a: int, b: int) -> int:
        return abs(a % self.width - b % self.width) + abs(a // self.width - b // self.width)


def opposite(direction: int) -> int:
    dx, dy = DIRECTION_DELTAS[direction]
    return DIRECTION_DELTAS.index((-dx, -dy))

