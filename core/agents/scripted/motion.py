"""The scripted pair's motion planner: shortest pose paths, space-time dodging, side-steps and parking."""

from __future__ import annotations

import heapq
from collections import deque

from core.agents.scripted.geometry import INF, INTERACT, MOVE_ACTIONS, NUM_DIRECTIONS, STAY, Geometry
from core.agents.scripted.records import Game, Memory, Task
from core.sim.constants import NUM_CHEFS

DETOUR_SLACK = 3  # a kept route may be this many steps longer than the shortest one before it is re-planned
OBSTACLE_RADIUS = 2  # plan around the other chef when it is this close (Manhattan); farther away it will move on
SPACETIME_RADIUS = 4  # plan the second chef in space and time when the chefs are this close (Manhattan)
SPACETIME_HORIZON = 16  # steps that space-time search looks ahead
SPACETIME_MAX_NODES = 600  # give up (and fall back to the plain planner) after this many expansions
DODGE_SLACK = 2  # extra steps the second chef may spend dodging so that the first one keeps its shortest way
PARK_MARGIN = 0  # a waiting chef parks off the other's way unless its target is ready by the time it arrives
PARK_SLACK = 1  # a parked chef stays put unless a spot this much closer to its target is free


class Motion:
    """Where each chef steps next, given the pair's tasks (see the package docstring, step 2)."""

    def __init__(self, geo: Geometry) -> None:
        self.geo = geo

    def clear_goal(self, game: Game, tasks: list[Task]) -> tuple[int, int] | None:
        """When a waiting chef occupies the only interaction cell of the other chef's target, the move that
        clears it: ``(chef, action)``, the waiting chef stepping off the other's way, or, when the other one
        blocks its only exit, the other chef backing off first. None when no goal needs clearing."""
        geo = self.geo
        for x in range(NUM_CHEFS):
            y = 1 - x
            target = tasks[y].target
            if not tasks[x].waiting or target < 0:
                continue
            y_pose = game.pos[y] * NUM_DIRECTIONS + game.ori[y]
            region = geo.region[game.pos[y]]
            goal_cells = {p // NUM_DIRECTIONS for p in geo.access[target] if geo.region[p // NUM_DIRECTIONS] == region}
            if y_pose in geo.access_set[target] or goal_cells != {game.pos[x]}:
                continue
            in_way = self._path_cells(y_pose, target) | goal_cells | {game.pos[y]}
            clear = geo.region_cells[region] - in_way
            step = self._cell_bfs(game.pos[x], clear, {game.pos[y]})
            if step is not None:
                return x, step[0]
            # Trapped: the other chef gets out of the way of the waiting one's exit.
            exit_path = self._cell_bfs(game.pos[x], clear, set())
            if exit_path is None:
                return None
            exit_cells = exit_path[1] | {game.pos[x]}
            step = self._cell_bfs(game.pos[y], geo.region_cells[region] - exit_cells, {game.pos[x]})
            if step is not None:
                return y, step[0]
        return None

    def park(self, game: Game, tasks: list[Task]) -> tuple[int, int] | None:
        """A chef that will wait a while by its target, where waiting would stand in the other chef's way
        (a shared interaction cell, a corridor), waits on the nearest cell off that way instead: ``(chef, action)``
        while it walks there or stays, None when no chef needs to park."""
        geo = self.geo
        for x in range(NUM_CHEFS):
            y = 1 - x
            task, other_task = tasks[x], tasks[y]
            if not task.waiting or task.target < 0 or other_task.target < 0:
                continue
            x_pose = game.pos[x] * NUM_DIRECTIONS + game.ori[x]
            dist = geo.dist_to[task.target]
            if task.ready_in <= dist[x_pose] + PARK_MARGIN:
                continue
            region = geo.region[game.pos[x]]
            x_goals = {
                p // NUM_DIRECTIONS for p in geo.access[task.target] if geo.region[p // NUM_DIRECTIONS] == region
            }
            y_pose = game.pos[y] * NUM_DIRECTIONS + game.ori[y]
            y_goals = {p // NUM_DIRECTIONS for p in geo.access[other_task.target]}
            in_way = y_goals | self._path_cells(y_pose, other_task.target) | {game.pos[y]}
            if not x_goals & in_way:
                continue  # waiting by the target bothers nobody

            # How close each free spot is to the target (fewest actions to face it from there).
            closeness = {c: geo.cell_distance(task.target, c) for c in geo.region_cells[region] - in_way - x_goals}
            if not closeness:
                continue
            best = min(closeness.values())
            if closeness.get(game.pos[x], INF) <= best + PARK_SLACK:
                return x, STAY
            step = self._cell_bfs(game.pos[x], {c for c, v in closeness.items() if v == best}, {game.pos[y]})
            if step is not None:
                return x, step[0]
        return None

    def _cell_bfs(self, start: int, wanted: set[int], avoid: set[int]) -> tuple[int, set[int]] | None:
        """Walk from ``start`` to the nearest cell of ``wanted``, around ``avoid``: ``(first move, cells on the
        way)``, or None when there is none."""
        geo = self.geo
        parent: dict[int, tuple[int, int]] = {start: (-1, -1)}
        queue = deque([start])
        while queue:
            c = queue.popleft()
            for a in MOVE_ACTIONS:
                nc = geo.step_cell[c][a]
                if nc == c or nc in avoid or nc in parent:
                    continue
                parent[nc] = (c, a)
                if nc in wanted:
                    cells = {nc}
                    move = a
                    while parent[nc][0] != start:
                        nc = parent[nc][0]
                        cells.add(nc)
                        move = parent[nc][1]
                    return move, cells
                queue.append(nc)
        return None

    def next_cell(self, cell: int, action: int) -> int:
        """The cell a chef on ``cell`` stands on after ``action`` (the other chef ignored)."""
        return self.geo.step_cell[cell][action] if action < NUM_DIRECTIONS else cell

    def move(
        self, game: Game, chef: int, task: Task, avoid: set[int], memory: Memory, other_task: Task
    ) -> tuple[int, bool]:
        """The chef's next action toward its task, and whether the other chef blocks every way there."""
        geo = self.geo
        memory.route[chef] = []
        if task.target < 0:
            return STAY, False
        pose = game.pos[chef] * NUM_DIRECTIONS + game.ori[chef]
        avoid = avoid - {game.pos[chef]}
        goals = geo.access_set[task.target]
        if pose in goals:
            return (INTERACT if task.interact else STAY), False
        dist = geo.dist_to[task.target]
        route = memory.kept_route[chef]
        # Keep last step's route while it is still open and not much longer than the shortest one: re-planning
        # from scratch each step flips between two ways round a ring as the other chef comes near and leaves.
        if (
            len(route) > 1
            and memory.route_key[chef] == task.key
            and route[0][0] == pose
            and geo.step_cell[game.pos[chef]][route[0][1]] not in avoid
            and len(route) - 1 <= dist[pose] + DETOUR_SLACK
        ):
            memory.route[chef] = route[1:]
            return route[0][1], False
        path = self._bfs(pose, goals, avoid)
        if path is not None:
            memory.route[chef] = path[1:]
            return path[0][1], False
        # The other chef stands in the only way (or on the only interaction cell).
        other = 1 - chef
        if not other_task.waiting and other_task.target >= 0:
            # It is busy and will leave: wait off its way out, as close to the goal as that allows.
            other_pose = game.pos[other] * NUM_DIRECTIONS + game.ori[other]
            its_way = self._path_cells(other_pose, other_task.target)
            here = game.pos[chef]
            options = [(STAY, here)] + [(a, geo.step_cell[here][a]) for a in MOVE_ACTIONS]
            spots = [(geo.cell_distance(task.target, c), a) for a, c in options if c not in its_way and c not in avoid]
            if spots:
                return min(spots)[1], True
        # Or it only waits: head there regardless and report the block, so the other one steps aside.
        best = min(MOVE_ACTIONS, key=lambda a: dist[geo.pose_after(pose, a)])
        if dist[geo.pose_after(pose, best)] >= INF:
            return STAY, False
        if geo.step_cell[game.pos[chef]][best] in avoid:
            return STAY, True
        return best, True

    def _bfs(self, start: int, goals: frozenset[int], avoid: set[int]) -> list[tuple[int, int]] | None:
        """A shortest pose path from ``start`` into ``goals`` with ``avoid`` cells blocked, as (pose, action) pairs.

        Each pair is a pose on the way and the move taken from it; the last pair is the goal pose with action -1.
        None when no path exists.
        """
        geo = self.geo
        parent: dict[int, tuple[int, int]] = {start: (-1, -1)}
        queue = deque([start])
        while queue:
            pose = queue.popleft()
            c = pose // NUM_DIRECTIONS
            for a in MOVE_ACTIONS:
                nc = geo.step_cell[c][a]
                if nc in avoid:
                    nc = c
                nxt = nc * NUM_DIRECTIONS + a
                if nxt in parent:
                    continue
                parent[nxt] = (pose, a)
                if nxt in goals:
                    path = [(nxt, -1)]
                    while nxt != start:
                        prev, move = parent[nxt]
                        path.append((prev, move))
                        nxt = prev
                    path.reverse()
                    return path
                queue.append(nxt)
        return None

    def timeline(self, game: Game, chef: int, action: int, memory: Memory) -> list[int]:
        """The cells ``chef`` will stand on this step and the next ones if it follows its route (then stays)."""
        cells = [game.pos[chef], self.next_cell(game.pos[chef], action)]
        cells += [pose // NUM_DIRECTIONS for pose, _ in memory.route[chef][1:]]
        return cells

    def dodge(self, game: Game, chef: int, task: Task, occupied: list[int], slack: int) -> int | None:
        """First action of a space-time A* path to the task that keeps clear of the other chef's timeline.

        ``occupied[t]`` is the other chef's cell at time t (its last cell afterwards). A move is ruled out when
        it would end on the other chef's next cell or swap cells with it, since both chefs would then stay.
        Returns None when there is no task to walk to, the chef is already there, or no such path arrives within
        ``slack`` steps of the chef's unhindered time (the caller then falls back to the plain planner).
        """
        geo = self.geo
        if task.target < 0:
            return None
        start = game.pos[chef] * NUM_DIRECTIONS + game.ori[chef]
        goals = geo.access_set[task.target]
        dist = geo.dist_to[task.target]
        if start in goals or dist[start] >= INF:
            return None
        if all(g // NUM_DIRECTIONS == occupied[-1] for g in goals):
            return None  # the other chef ends up on the only interaction cell: no path, and searching is slow
        last = len(occupied) - 1
        horizon = min(SPACETIME_HORIZON, dist[start] + slack)
        heap = [(dist[start], dist[start], 0, start, -1)]
        seen: set[tuple[int, int]] = set()
        expanded = 0
        while heap:
            _, h, t, pose, first = heapq.heappop(heap)
            if pose in goals:
                return first
            key = (pose, min(t, last))  # once the other chef has arrived, time no longer matters
            if key in seen or t + h > horizon:
                continue
            seen.add(key)
            expanded += 1
            if expanded > SPACETIME_MAX_NODES:
                return None
            c = pose // NUM_DIRECTIONS
            here, there = occupied[min(t, last)], occupied[min(t + 1, last)]
            for a in (*MOVE_ACTIONS, STAY):
                nxt = pose if a == STAY else geo.step_cell[c][a] * NUM_DIRECTIONS + a
                nc = nxt // NUM_DIRECTIONS
                if nc == there or (nc == here and c == there):
                    continue
                nh = dist[nxt]
                if nh >= INF:
                    continue
                heapq.heappush(heap, (t + 1 + nh, nh, t + 1, nxt, a if t == 0 else first))
        return None

    def _path_cells(self, pose: int, target: int) -> set[int]:
        """Cells of a static shortest path from ``pose`` to ``target``'s interaction poses (the other chef ignored)."""
        geo = self.geo
        dist = geo.dist_to[target]
        cells = {pose // NUM_DIRECTIONS}
        while dist[pose] > 0 and dist[pose] < INF:
            pose = min((geo.pose_after(pose, a) for a in MOVE_ACTIONS), key=lambda p: dist[p])
            cells.add(pose // NUM_DIRECTIONS)
        return cells

    def side_step(self, game: Game, chef: int, task: Task, other: int, other_task: Task) -> int | None:
        """A move that takes ``chef`` off the other chef's way (None when it has nowhere to go)."""
        geo = self.geo
        here = game.pos[chef]
        other_pose = game.pos[other] * NUM_DIRECTIONS + game.ori[other]
        path = self._path_cells(other_pose, other_task.target) if other_task.target >= 0 else set()
        dist = geo.dist_to[task.target] if task.target >= 0 else None
        options = []
        for a in MOVE_ACTIONS:
            nc = geo.step_cell[here][a]
            if nc == here or nc == game.pos[other]:
                continue
            on_path = nc in path
            away = -geo.manhattan(nc, game.pos[other])
            own = dist[nc * NUM_DIRECTIONS + a] if dist is not None else 0
            options.append((on_path, own, away, a))
        if not options:
            return None
        return min(options)[3]

