"""A scripted Overcooked chef pair: a greedy task planner over a BFS motion planner that plays every batlab layout.

``ScriptedPair(layout, epsilon=..., seed=...).act(state)`` returns the (B, 2) joint actions for a batch of games;
``scripted_rollout`` plays whole games with it. Each game of a batch is planned on its own (a plain Python loop:
this is a baseline and a test oracle, not the hot path), from BFS distance tables built once per layout:

1. **Tasks.** Each chef lists candidate tasks for what it holds: deliver a soup; bring a dish to a cooking or ready
   pot; put an onion into a filling pot; fetch a dish, an onion or a soup lying on a counter; hand an object to
   the other chef over a shared counter when it cannot reach the object's destination itself (forced_coordination);
   store a useless object on a counter to free its hands; wait. A task scores ``tier - cost``, the tier ranking
   how useful it is and the cost being its length in steps. Tasks *claim* resources (the onions a pot still needs,
   the dish a pot needs, an object lying on a counter, a free counter), so the chefs never do one job twice: the
   pair's assignment is the better of the two greedy orders (chef 0 picks first, or chef 1 does).
2. **Motion.** The chef with the more valuable task takes its shortest way (BFS over poses, i.e. cell and
   facing); the other one plans around it in space and time (A* that keeps off the first chef's next cells), or,
   when that costs too much, the first one goes round the second. A chef that waits steps off the other's way,
   and a chef that waits for a while parks off it.
3. **Deadlocks.** A chef that tried to move and stayed put for a few steps takes a random move, and a game whose
   state has not changed for a long while (nothing cooking either) gets a short burst of random actions.

With ``epsilon > 0`` each chef's action is replaced, with that probability, by a uniformly random one. Each batch
slot has its own generator seeded from ``seed`` and the slot, so a game replays identically for a seed whatever
else is in the batch.
"""

from __future__ import annotations

import heapq
import random
from collections import deque
from collections.abc import Hashable
from dataclasses import dataclass, field, fields
from typing import TypedDict

import torch

from core.sim.constants import (
    COOK_TIME,
    DELIVERY_REWARD,
    DIRECTION_DELTAS,
    NUM_ACTIONS,
    NUM_CHEFS,
    ONIONS_PER_SOUP,
    Action,
    Obj,
)
from core.sim.dynamics import step
from core.sim.layout import Layout, Terrain
from core.sim.layouts import load_layout
from core.sim.state import State, initial_state

INF = 10**9  # distance of an unreachable pose or target
NUM_DIRECTIONS = len(DIRECTION_DELTAS)
MOVE_ACTIONS: tuple[int, ...] = tuple(range(NUM_DIRECTIONS))  # NORTH, SOUTH, EAST, WEST share the Direction codes
STAY = int(Action.STAY)
INTERACT = int(Action.INTERACT)
EMPTY, ONION, DISH, SOUP = int(Obj.EMPTY), int(Obj.ONION), int(Obj.DISH), int(Obj.SOUP)

# Task tiers: a task scores tier - cost (cost in steps), so any task of a higher tier beats a lower one while costs
# stay below the gaps (they do: the largest built-in layout has paths of about 20 steps).
TIER_DELIVER = 1000  # hold a soup: serve it
TIER_DISH_TO_POT = 900  # hold a dish: take the soup of a cooking or ready pot
TIER_COUNTER_SOUP = 850  # a finished soup lies on a counter: pick it up (then serve it)
TIER_ONION_TO_POT = 800  # hold an onion: put it into a filling pot
TIER_FETCH_DISH_URGENT = 750  # a pot will be ready by the time a dish arrives
TIER_FETCH_ONION = 700  # a pot is filling: fetch an onion for it
TIER_FETCH_DISH = 600  # a pot has a soup on the way, but not soon
TIER_MAKE_ROOM = 500  # the partner's hands and counters are all full: clear a shared counter (rare, so it ranks high)
TIER_DISH_FOR_FILLING = 450  # hold a dish for a pot that is still filling: wait by it
TIER_FUTURE_ONION = 400  # every pot is busy: fetch the onion the next soup will need
TIER_DISH_FOR_SOLE_FILLER = 300  # fetch a dish for a filling pot that only this chef can fill (it may store it)
TIER_WAIT = 200  # hold an object nobody needs now: wait by where it will be needed
TIER_IDLE = 0  # nothing useful: stay out of the way
STORE_PENALTY = 300  # a store-then-do task ranks this far below doing it with free hands, so stores only unjam
HANDOVER_PENALTY = 2  # a hand-over is a detour for both chefs: prefer a direct route at equal cost
ONION_FILL_BONUS = 4  # per onion already in a pot: finish the fullest pot first, so soups start cooking sooner
HYSTERESIS_BONUS = 1  # keep last step's task at near-equal scores, so chefs do not flip between two plans
ETA_WEIGHT = 0.5  # how much a dish task is penalised per step it would wait for the pot after arriving

# Timing estimates.
DISH_URGENCY_SLACK = 2  # a dish fetch is urgent when the pot is ready no later than this many steps after arrival
FILL_STEP_ESTIMATE = 8  # rough steps to bring one more onion to a filling pot (for its time-to-ready estimate)
SOUP_TAKE_ESTIMATE = 2  # steps after a pot is ready before a dish-holder has emptied it
STORE_CHOICES = 2  # free counters considered for storing a held object

# Motion.
DETOUR_SLACK = 3  # a kept route may be this many steps longer than the shortest one before it is re-planned
OBSTACLE_RADIUS = 2  # plan around the other chef when it is this close (Manhattan); farther away it will move on
SPACETIME_RADIUS = 4  # plan the second chef in space and time when the chefs are this close (Manhattan)
SPACETIME_HORIZON = 16  # steps that space-time search looks ahead
SPACETIME_MAX_NODES = 600  # give up (and fall back to the plain planner) after this many expansions
DODGE_SLACK = 2  # extra steps the second chef may spend dodging so that the first one keeps its shortest way
PARK_MARGIN = 0  # a waiting chef parks off the other's way unless its target is ready by the time it arrives
PARK_SLACK = 1  # a parked chef stays put unless a spot this much closer to its target is free

# Deadlock breakers.
STUCK_LIMIT = 3  # steps a chef may try to move without moving before it takes a random move
NO_PROGRESS_LIMIT = 40  # steps a game's state may stay the same, with nothing cooking, before a random burst
RANDOM_BURST_STEPS = 4  # length of that burst


# ---------------------------------------------------------------------------------------------- layout tables


class _Geometry:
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
        back = self.facing[c][_opposite(a)]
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


def _opposite(direction: int) -> int:
    dx, dy = DIRECTION_DELTAS[direction]
    return DIRECTION_DELTAS.index((-dx, -dy))


# ---------------------------------------------------------------------------------------------- planning data


@dataclass
class _Task:
    score: float
    kind: str
    target: int  # the cell to face and interact with; -1 for idling
    claims: tuple[Hashable, ...] = ()
    interact: bool = True  # press INTERACT on arrival (waiting at a pot with INTERACT is harmless)
    waiting: bool = False  # a task that only waits: its chef steps aside for the other one
    ready_in: int = 0  # for a waiting task, steps until the target can take what the chef holds

    @property
    def key(self) -> tuple[str, int]:
        return (self.kind, self.target)


def _idle_task() -> _Task:
    """A fresh idle task (tasks are mutated by the hysteresis bonus, so none may be shared)."""
    return _Task(TIER_IDLE, "idle", -1, interact=False, waiting=True)


@dataclass
class _Memory:
    """What a game's planner remembers between steps, and its random generator."""

    rng: random.Random
    last_timestep: int = -1
    prev_pos: list[int] = field(default_factory=lambda: [-1, -1])
    tried_move: list[bool] = field(default_factory=lambda: [False, False])
    stuck: list[int] = field(default_factory=lambda: [0, 0])
    last_key: list[tuple[str, int] | None] = field(default_factory=lambda: [None, None])
    route: list[list[tuple[int, int]]] = field(default_factory=lambda: [[], []])  # planned this step
    kept_route: list[list[tuple[int, int]]] = field(default_factory=lambda: [[], []])  # planned last step
    route_key: list[tuple[str, int] | None] = field(default_factory=lambda: [None, None])
    signature: tuple[object, ...] | None = None  # the game state last step, to notice when nothing changes
    unchanged: int = 0
    burst: int = 0

    def reset_plans(self) -> None:
        """Forget everything but the random generator."""
        fresh = _Memory(rng=self.rng)
        for f in fields(self):
            setattr(self, f.name, getattr(fresh, f.name))


@dataclass
class _Game:
    """One game's state, as plain Python values."""

    pos: list[int]
    ori: list[int]
    held: list[int]
    counter_objects: dict[int, int]  # counter cell -> Obj, for the counters a chef can reach
    pots: dict[int, tuple[int, int]]  # pot cell -> (onions, tick), for the pots a chef can reach


# ---------------------------------------------------------------------------------------------- the pair


class ScriptedPair:
    """A scripted pair of chefs for one layout; ``act`` plans every game of a batch independently."""

    def __init__(self, layout: Layout | str, *, epsilon: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must lie in [0, 1], got {epsilon}")
        self.layout = load_layout(layout) if isinstance(layout, str) else layout
        self.epsilon = float(epsilon)
        self.seed = int(seed)
        self.geo = _Geometry(self.layout)
        self._memory: list[_Memory] = []

    def reset(self) -> None:
        """Forget every game's memory and re-seed, so the next games replay exactly."""
        self._memory = []

    def _new_memory(self, game: int) -> _Memory:
        # One generator per batch slot, seeded by (seed, slot): a game plays the same whatever else is in the
        # batch, and a string seed is hashed the same way in every Python process.
        return _Memory(rng=random.Random(f"batlab-scripted:{self.seed}:{game}"))

    # ------------------------------------------------------------------ public

    def act(self, state: State) -> torch.Tensor:
        """The (B, 2) int64 joint actions for ``state``, on ``state.device``."""
        batch = state.batch_size
        if len(self._memory) != batch:
            self._memory = [self._new_memory(b) for b in range(batch)]
        pos = state.pos.tolist()
        ori = state.ori.tolist()
        held = state.held.tolist()
        objects = state.objects.tolist()
        pot_onions = state.pot_onions.tolist()
        pot_tick = state.pot_tick.tolist()
        timestep = state.timestep.tolist()
        geo = self.geo
        actions: list[list[int]] = []
        for b in range(batch):
            game = _Game(
                pos=pos[b],
                ori=ori[b],
                held=held[b],
                counter_objects={k: objects[b][k] for k in geo.counters if objects[b][k] != EMPTY},
                pots={p: (pot_onions[b][p], pot_tick[b][p]) for p in geo.pots},
            )
            memory = self._memory[b]
            if timestep[b] <= memory.last_timestep:  # a new episode in this slot: forget the old one's plans
                memory.reset_plans()
            memory.last_timestep = timestep[b]
            joint = self._plan(game, memory)
            for chef in range(NUM_CHEFS):
                # One draw per chef per step whatever happens, so the random stream does not depend on the plan.
                if memory.rng.random() < self.epsilon:
                    joint[chef] = memory.rng.randrange(NUM_ACTIONS)
                    memory.tried_move[chef] = False
            actions.append(joint)
        return torch.tensor(actions, dtype=torch.long, device=state.device)

    # ------------------------------------------------------------------ one game

    def _plan(self, game: _Game, memory: _Memory) -> list[int]:
        geo = self.geo
        for chef in range(NUM_CHEFS):
            moved = game.pos[chef] != memory.prev_pos[chef]
            memory.stuck[chef] = memory.stuck[chef] + 1 if memory.tried_move[chef] and not moved else 0
            memory.prev_pos[chef] = game.pos[chef]

        signature = (
            tuple(game.pos),
            tuple(game.held),
            tuple(sorted(game.counter_objects.items())),
            tuple(sorted(game.pots.items())),
        )
        memory.unchanged = memory.unchanged + 1 if signature == memory.signature else 0
        memory.signature = signature
        if memory.unchanged >= NO_PROGRESS_LIMIT:
            # A safety net: some situation the planner does not untangle. Shake the game up for a few steps.
            memory.burst = RANDOM_BURST_STEPS
            memory.unchanged = 0
        if memory.burst > 0:
            memory.burst -= 1
            memory.tried_move = [False, False]
            return [memory.rng.randrange(NUM_ACTIONS) for _ in range(NUM_CHEFS)]

        tasks = self._assign(game, memory)
        for chef in range(NUM_CHEFS):
            memory.last_key[chef] = tasks[chef].key

        first = 0 if tasks[0].score >= tasks[1].score else 1
        second = 1 - first
        actions = [STAY, STAY]
        nxt = list(game.pos)
        blocked = [False, False]

        clearing = self._clear_goal(game, tasks)
        if clearing is None:
            clearing = self._park(game, tasks)
        if clearing is not None:
            # A waiting chef stands on the only cell the other needs: one of them moves off first, the other
            # plans around that move.
            mover, action = clearing
            other = 1 - mover
            actions[mover] = action
            nxt[mover] = self._next_cell(game.pos[mover], action)
            memory.route[mover] = []
            actions[other], blocked[other] = self._move(
                game, other, tasks[other], {nxt[mover], game.pos[mover]}, memory, tasks[mover]
            )
            nxt[other] = self._next_cell(game.pos[other], actions[other])
            return self._finish(game, memory, tasks, actions, nxt, blocked, mover, other)

        near = geo.manhattan(game.pos[0], game.pos[1]) <= OBSTACLE_RADIUS
        dodge = None
        spacetime = geo.manhattan(game.pos[0], game.pos[1]) <= SPACETIME_RADIUS and tasks[second].target >= 0
        if spacetime:
            # The first chef takes its shortest way as if alone, when the second one can plan around it in time
            # at a small delay; otherwise the first one goes round the second as usual.
            actions[first], blocked[first] = self._move(game, first, tasks[first], set(), memory, tasks[second])
            timeline = self._timeline(game, first, actions[first], memory)
            dodge = self._dodge(game, second, tasks[second], timeline, DODGE_SLACK)
        if dodge is None:
            own_avoid = {game.pos[second]} if near else set()
            actions[first], blocked[first] = self._move(game, first, tasks[first], own_avoid, memory, tasks[second])
            if spacetime:
                timeline = self._timeline(game, first, actions[first], memory)
                dodge = self._dodge(game, second, tasks[second], timeline, SPACETIME_HORIZON)
        nxt[first] = self._next_cell(game.pos[first], actions[first])
        avoid = {nxt[first], game.pos[first]} if near else {nxt[first]}
        if dodge is not None:
            actions[second] = dodge
            memory.route[second] = []
        else:
            actions[second], blocked[second] = self._move(game, second, tasks[second], avoid, memory, tasks[first])
        nxt[second] = self._next_cell(game.pos[second], actions[second])

        # Step aside: the lower-ranked chef makes way when it blocks the first one, and a chef that only waits
        # makes way for a blocked partner. When the one making way is trapped (a dead end behind it, the other
        # chef in its only exit), the other one backs off instead to let it out.
        movers = []
        if blocked[first]:
            movers = [second, first]
        elif blocked[second] and tasks[first].waiting:
            movers = [first, second]
        for mover in movers:
            other = 1 - mover
            if actions[mover] == INTERACT and not tasks[mover].waiting:
                break  # it is doing its job right now and leaves afterwards; stepping aside would only delay it
            side = self._side_step(game, mover, tasks[mover], other, tasks[other])
            if side is not None:
                actions[mover] = side
                nxt[mover] = self._next_cell(game.pos[mover], side)
                break

        return self._finish(game, memory, tasks, actions, nxt, blocked, first, second)

    def _finish(
        self,
        game: _Game,
        memory: _Memory,
        tasks: list[_Task],
        actions: list[int],
        nxt: list[int],
        blocked: list[bool],
        first: int,
        second: int,
    ) -> list[int]:
        """Resolve collisions, break standoffs and update the memory; returns the joint action."""
        # Never walk into a collision (both would stay anyway): the second chef waits instead.
        if nxt[0] == nxt[1] or (nxt[0] == game.pos[1] and nxt[1] == game.pos[0]):
            loser = second if nxt[second] != game.pos[second] else first
            actions[loser] = STAY
            nxt[loser] = game.pos[loser]

        for chef in range(NUM_CHEFS):
            if memory.stuck[chef] >= STUCK_LIMIT:
                actions[chef] = memory.rng.choice(MOVE_ACTIONS)
                memory.stuck[chef] = 0
                memory.route[chef] = []
            # A chef held up by the other one counts as trying to move, so a standoff ends in a random move.
            memory.tried_move[chef] = blocked[chef] or self._next_cell(game.pos[chef], actions[chef]) != game.pos[chef]
            # A route is only kept when this step's action is its first move (not a side-step or a wait).
            memory.kept_route[chef] = memory.route[chef] if memory.route[chef] else []
            memory.route_key[chef] = tasks[chef].key
        return actions

    def _clear_goal(self, game: _Game, tasks: list[_Task]) -> tuple[int, int] | None:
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

    def _park(self, game: _Game, tasks: list[_Task]) -> tuple[int, int] | None:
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

    def _next_cell(self, cell: int, action: int) -> int:
        return self.geo.step_cell[cell][action] if action < NUM_DIRECTIONS else cell

    # ------------------------------------------------------------------ motion

    def _move(
        self, game: _Game, chef: int, task: _Task, avoid: set[int], memory: _Memory, other_task: _Task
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

    def _timeline(self, game: _Game, chef: int, action: int, memory: _Memory) -> list[int]:
        """The cells ``chef`` will stand on this step and the next ones if it follows its route (then stays)."""
        cells = [game.pos[chef], self._next_cell(game.pos[chef], action)]
        cells += [pose // NUM_DIRECTIONS for pose, _ in memory.route[chef][1:]]
        return cells

    def _dodge(self, game: _Game, chef: int, task: _Task, occupied: list[int], slack: int) -> int | None:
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

    def _side_step(self, game: _Game, chef: int, task: _Task, other: int, other_task: _Task) -> int | None:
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

    # ------------------------------------------------------------------ tasks

    def _assign(self, game: _Game, memory: _Memory) -> list[_Task]:
        """The pair's tasks: the better of the two greedy orders over both chefs' candidate lists."""
        capacity = self._capacities(game)
        candidates = [self._candidates(game, chef) for chef in range(NUM_CHEFS)]
        for chef in range(NUM_CHEFS):
            for task in candidates[chef]:
                if task.key == memory.last_key[chef]:
                    task.score += HYSTERESIS_BONUS
            candidates[chef].sort(key=lambda t: -t.score)
        best: list[_Task] | None = None
        best_total = -float("inf")
        for order in ((0, 1), (1, 0)):
            left = dict(capacity)
            chosen: list[_Task] = [_idle_task(), _idle_task()]
            for chef in order:
                for task in candidates[chef]:
                    if all(left.get(c, 0) > 0 for c in task.claims):
                        for c in task.claims:
                            left[c] -= 1
                        chosen[chef] = task
                        break
            total = chosen[0].score + chosen[1].score
            if total > best_total:
                best, best_total = chosen, total
        assert best is not None
        return best

    def _capacities(self, game: _Game) -> dict[Hashable, int]:
        """How many chefs may claim each resource this step."""
        cap: dict[Hashable, int] = {}
        onions_needed = dishes_needed = future_onions = 0
        for p, (n, tick) in game.pots.items():
            if tick < 0 and n < ONIONS_PER_SOUP:
                cap[("onion", p)] = ONIONS_PER_SOUP - n
                onions_needed += ONIONS_PER_SOUP - n
            else:
                future_onions += ONIONS_PER_SOUP  # the soup after this one
            if n > 0 or tick >= 0:
                cap[("dish", p)] = 1
                dishes_needed += 1
        lying = list(game.counter_objects.values())
        onions_lying, dishes_lying = lying.count(ONION), lying.count(DISH)
        for k in self.geo.counters:
            cap[("counter", k) if k in game.counter_objects else ("free", k)] = 1
        cap["onion_total"] = onions_needed
        # A dispenser fetch is only worth it when the onions already lying on counters do not cover the need.
        cap["onion_disp"] = max(0, onions_needed - onions_lying)
        cap["future"] = future_onions
        cap["future_disp"] = max(0, future_onions - max(0, onions_lying - onions_needed))
        cap["dish_total"] = dishes_needed
        cap["dish_disp"] = max(0, dishes_needed - dishes_lying)
        cap["dish_waiting"] = 1
        return cap

    def _candidates(self, game: _Game, chef: int) -> list[_Task]:
        held = game.held[chef]
        if held == SOUP:
            tasks = self._soup_tasks(game, chef)
        elif held == DISH:
            tasks = self._dish_tasks(game, chef)
        elif held == ONION:
            tasks = self._onion_tasks(game, chef)
        else:
            tasks = self._empty_tasks(game, chef, extra=0)
        tasks.append(_idle_task())
        return tasks

    # Distances ---------------------------------------------------------

    def _pose(self, game: _Game, chef: int) -> int:
        return game.pos[chef] * NUM_DIRECTIONS + game.ori[chef]

    def _region(self, game: _Game, chef: int) -> int:
        return self.geo.region[game.pos[chef]]

    def _reach(self, game: _Game, chef: int, target: int) -> int:
        """Steps for ``chef`` to interact with ``target`` (INF when it cannot)."""
        d = self.geo.dist_to[target][self._pose(game, chef)]
        return d + 1 if d < INF else INF

    def _hop(self, region: int, source: int, target: int) -> int:
        """Steps from interacting with ``source`` to interacting with ``target`` in ``region``."""
        d = self.geo.between[region][source][target]
        return d + 1 if d < INF else INF

    def _handover(self, game: _Game, chef: int, start: int, destinations: list[int], obj: int) -> tuple[int, int]:
        """Best shared counter to leave ``obj`` on for the other chef, who takes it to one of ``destinations``.

        ``start`` is where the chef is coming from (-1: its current pose). Returns ``(counter, cost)`` with the
        cost counted to the object's arrival, or ``(-1, INF)`` when no counter serves.
        """
        geo = self.geo
        mine, theirs = self._region(game, chef), self._region(game, 1 - chef)
        if mine == theirs:
            return -1, INF
        shared = [k for k in geo.counters if {mine, theirs} <= geo.target_regions[k]]
        free = [k for k in shared if k not in game.counter_objects]
        if not free or self._partner_needs_shared(game, chef):
            return -1, INF
        # Keep the last free shared counter for the other kind of object unless one of those already waits
        # there: a counter row full of onions would otherwise stop every dish, and the game, for good.
        lying = {game.counter_objects[k] for k in shared if k in game.counter_objects}
        others_waiting = any(o != obj for o in lying)
        if len(free) < 2 and not others_waiting and obj != SOUP:
            return -1, INF
        best, best_cost = -1, INF
        for k in free:
            to_k = self._reach(game, chef, k) if start < 0 else self._hop(mine, start, k)
            onward = min((self._hop(theirs, k, t) for t in destinations), default=INF)
            if to_k < INF and onward < INF and to_k + onward < best_cost:
                best, best_cost = k, to_k + onward
        return best, best_cost

    def _partner_needs_shared(self, game: _Game, chef: int) -> bool:
        """Whether the other chef, working apart, holds something and has no free counter of its own: then the
        shared counters are its only way to free its hands, and this chef must not take the last free one. When
        both chefs are in that spot, the one that reaches a pot (it finishes the soups) goes first, else chef 0."""
        other = 1 - chef
        if not self._cornered(game, other):
            return False
        both = {self._region(game, chef), self._region(game, other)}
        free_shared = [
            k for k in self.geo.counters if both <= self.geo.target_regions[k] and k not in game.counter_objects
        ]
        if len(free_shared) > 1:
            return False
        if not self._cornered(game, chef):
            return True
        reaches_pot = [any(self._region(game, c) in self.geo.target_regions[p] for p in game.pots) for c in (0, 1)]
        if reaches_pot[chef] != reaches_pot[other]:
            return reaches_pot[other]
        return other == 0

    def _cornered(self, game: _Game, chef: int) -> bool:
        """The chef works apart, holds something and every counter only it reaches is taken."""
        geo = self.geo
        mine, theirs = self._region(game, chef), self._region(game, 1 - chef)
        if mine == theirs or game.held[chef] == EMPTY:
            return False
        own = [k for k in geo.counters if mine in geo.target_regions[k] and theirs not in geo.target_regions[k]]
        return all(k in game.counter_objects for k in own)

    def _partner_fills(self, game: _Game, chef: int, pot: int) -> bool:
        """Whether the other chef can put onions into ``pot`` (else only ``chef`` can finish filling it)."""
        return self._region(game, 1 - chef) in self.geo.target_regions[pot]

    @staticmethod
    def _eta(n: int, tick: int) -> int:
        """Steps until a pot's soup is ready (a rough guess while it still fills)."""
        if tick >= COOK_TIME:
            return 0
        if tick >= 0:
            return COOK_TIME - tick
        return COOK_TIME + (ONIONS_PER_SOUP - n) * FILL_STEP_ESTIMATE

    # Per held object ---------------------------------------------------

    def _soup_tasks(self, game: _Game, chef: int) -> list[_Task]:
        tasks = []
        for s in self.geo.serving:
            d = self._reach(game, chef, s)
            if d < INF:
                tasks.append(_Task(TIER_DELIVER - d, "deliver", s))
        if not tasks:
            k, cost = self._handover(game, chef, -1, self.geo.serving, SOUP)
            if k >= 0:
                tasks.append(_Task(TIER_DELIVER - cost - HANDOVER_PENALTY, "hand_soup", k, (("free", k),)))
        return tasks

    def _dish_tasks(self, game: _Game, chef: int) -> list[_Task]:
        tasks = []
        reachable_pot = False
        for p, (n, tick) in game.pots.items():
            d = self._reach(game, chef, p)
            if d >= INF:
                continue
            reachable_pot = True
            if n == 0 and tick < 0:
                tasks.append(_Task(TIER_WAIT - d, "dish_wait", p, waiting=True, ready_in=self._eta(n, tick)))
                continue
            eta = self._eta(n, tick)
            cooking = tick >= 0 or n >= ONIONS_PER_SOUP
            if cooking:
                tier = TIER_DISH_TO_POT
            elif self._partner_fills(game, chef, p):
                tier = TIER_DISH_FOR_FILLING
            else:
                # Nobody else can fill this pot: holding the dish would stop the soup it waits for.
                tier = TIER_WAIT
            claims: tuple[Hashable, ...] = (("dish", p), "dish_total")
            if not cooking:
                # Only one chef may stand by a filling pot with a dish: two would leave nobody to fill the pots.
                claims += ("dish_waiting",)
            tasks.append(_Task(tier - max(d, eta) - d / 10, "dish_pot", p, claims, waiting=eta > d, ready_in=eta))
        if not reachable_pot:
            k, cost = self._handover(game, chef, -1, list(game.pots), DISH)
            if k >= 0:
                tasks.append(
                    _Task(TIER_DISH_TO_POT - cost - HANDOVER_PENALTY, "hand_dish", k, ("dish_total", ("free", k)))
                )
        tasks += self._store_tasks(game, chef)
        return tasks

    def _onion_tasks(self, game: _Game, chef: int) -> list[_Task]:
        tasks = []
        reachable_pot = False
        for p, (n, tick) in game.pots.items():
            d = self._reach(game, chef, p)
            if d >= INF:
                continue
            reachable_pot = True
            if tick < 0 and n < ONIONS_PER_SOUP:
                score = TIER_ONION_TO_POT - d + n * ONION_FILL_BONUS
                tasks.append(_Task(score, "onion_pot", p, (("onion", p), "onion_total")))
            else:
                ready = self._eta(n, tick) + SOUP_TAKE_ESTIMATE
                tasks.append(_Task(TIER_WAIT - d, "onion_wait", p, ("future",), waiting=True, ready_in=ready))
        if not reachable_pot:
            k, cost = self._handover(game, chef, -1, list(game.pots), ONION)
            if k >= 0:
                score = TIER_ONION_TO_POT - cost - HANDOVER_PENALTY
                tasks.append(_Task(score, "hand_onion", k, ("onion_total", ("free", k))))
                tasks.append(_Task(TIER_WAIT - cost, "hand_onion_later", k, ("future", ("free", k))))
        tasks += self._store_tasks(game, chef)
        return tasks

    def _store_tasks(self, game: _Game, chef: int) -> list[_Task]:
        """Put the held object on the nearest free counter, then do an empty-handed task (claims included)."""
        geo = self.geo
        mine, theirs = self._region(game, chef), self._region(game, 1 - chef)
        keep_shared_free = self._partner_needs_shared(game, chef)
        spots = []
        for k in geo.counters:
            if k in game.counter_objects:
                continue
            d = self._reach(game, chef, k)
            # Shared counters carry hand-overs: keep them free when the chefs work apart.
            if mine != theirs and theirs in geo.target_regions[k]:
                if keep_shared_free:
                    continue
                d += FILL_STEP_ESTIMATE
            if d < INF:
                spots.append((d, k))
        # Only tasks that need what the chef does not hold: storing a dish to fetch a dish helps nobody.
        wanted = {
            DISH: ("fetch_onion", "hand_fetch_onion", "counter_soup", "make_room"),
            ONION: ("fetch_dish", "hand_fetch_dish", "counter_soup", "make_room"),
        }.get(game.held[chef], ())
        tasks = []
        # Two spots, so that when both chefs want to store, the one that loses the nearest still has one.
        for d, k in sorted(spots)[:STORE_CHOICES]:
            then = self._empty_tasks(game, chef, extra=d)
            tasks += [
                _Task(t.score - STORE_PENALTY, "store", k, t.claims + (("free", k),)) for t in then if t.kind in wanted
            ]
        return tasks

    def _empty_tasks(self, game: _Game, chef: int, *, extra: int) -> list[_Task]:
        """Tasks for free hands; ``extra`` steps are added to every cost (used by store-then-do tasks)."""
        geo = self.geo
        region = self._region(game, chef)
        tasks: list[_Task] = []
        serving_reachable = any(geo.dist_to[s][self._pose(game, chef)] < INF for s in geo.serving)

        partner_region = self._region(game, 1 - chef)

        def partner_takes(claim: Hashable | None) -> bool:
            """Whether the source is a counter object the partner can take itself: picking it up only to hand
            it over again would undo the hand-over."""
            return claim is not None and partner_region != region and partner_region in geo.target_regions[claim[1]]

        def partner_fetches(dispensers: list[int]) -> bool:
            """Whether the partner reaches a dispenser itself: then hand-overs only slow both chefs down."""
            return any(partner_region in geo.target_regions[s] for s in dispensers)

        hand_dishes = not partner_fetches(geo.dish_dispensers)
        hand_onions = not partner_fetches(geo.onion_dispensers)

        def sources(dispensers: list[int], obj: int) -> list[tuple[int, int, Hashable | None]]:
            """(cell, steps to interact with it, claim) of every place to get ``obj``."""
            out = []
            for s in dispensers:
                d = self._reach(game, chef, s)
                if d < INF:
                    out.append((s, d + extra, None))
            for k, o in game.counter_objects.items():
                if o == obj:
                    d = self._reach(game, chef, k)
                    if d < INF:
                        out.append((k, d + extra, ("counter", k)))
            return out

        # A finished soup on a counter.
        if serving_reachable:
            for k, o in game.counter_objects.items():
                if o == SOUP:
                    d = self._reach(game, chef, k)
                    if d < INF:
                        onward = min(self._hop(region, k, s) for s in geo.serving)
                        tasks.append(
                            _Task(TIER_COUNTER_SOUP - d - extra - onward, "counter_soup", k, (("counter", k),))
                        )

        pots_reachable = [p for p in game.pots if self._reach(game, chef, p) < INF]

        # The partner holds something and every counter it reaches is taken, so it can neither free its hands
        # nor pass anything on: take an onion or a dish off a counter both chefs reach to make room for it.
        partner = 1 - chef
        partner_pose = game.pos[partner] * NUM_DIRECTIONS + game.ori[partner]
        if game.held[partner] != EMPTY and partner_region != region:
            jammed = all(k in game.counter_objects or geo.dist_to[k][partner_pose] >= INF for k in geo.counters)
            if jammed:
                for k, o in game.counter_objects.items():
                    if o != SOUP and {region, partner_region} <= geo.target_regions[k]:
                        d = self._reach(game, chef, k)
                        if d < INF:
                            tasks.append(_Task(TIER_MAKE_ROOM - d - extra, "make_room", k, (("counter", k),)))
        # Dishes, for pots with a soup on the way.
        for s, d, claim in sources(geo.dish_dispensers, DISH):
            source_claim = (claim,) if claim is not None else ("dish_disp",)
            for p, (n, tick) in game.pots.items():
                if n == 0 and tick < 0:
                    continue
                eta = self._eta(n, tick)
                if p in pots_reachable:
                    cost = d + self._hop(region, s, p)
                    kind, claims = "fetch_dish", (("dish", p), "dish_total") + source_claim
                elif partner_takes(claim) or not hand_dishes:
                    continue
                else:
                    _, cost = self._handover(game, chef, s, [p], DISH)
                    cost += d
                    kind, claims = "hand_fetch_dish", ("dish_total",) + source_claim
                if cost >= INF:
                    continue
                if eta <= cost + DISH_URGENCY_SLACK:
                    tier = TIER_FETCH_DISH_URGENT
                elif tick >= 0 or self._partner_fills(game, chef, p):
                    tier = TIER_FETCH_DISH
                else:
                    tier = TIER_DISH_FOR_SOLE_FILLER
                tasks.append(_Task(tier - cost - ETA_WEIGHT * max(0, eta - cost), kind, s, claims))

        # Onions, for filling pots now or, at a lower tier, for the next soup of a busy pot.
        for s, d, claim in sources(geo.onion_dispensers, ONION):
            for p, (n, tick) in game.pots.items():
                filling = tick < 0 and n < ONIONS_PER_SOUP
                if p in pots_reachable:
                    cost = d + self._hop(region, s, p)
                    kind = "fetch_onion"
                    claims: tuple[Hashable, ...] = (("onion", p), "onion_total") if filling else ("future",)
                elif partner_takes(claim) or not hand_onions:
                    continue
                else:
                    _, cost = self._handover(game, chef, s, [p], ONION)
                    cost += d
                    kind = "hand_fetch_onion"
                    claims = ("onion_total",) if filling else ("future",)
                if cost >= INF:
                    continue
                if claim is not None:
                    claims += (claim,)
                else:
                    claims += ("onion_disp",) if filling else ("future_disp",)
                if filling:
                    tasks.append(_Task(TIER_FETCH_ONION - cost + n * ONION_FILL_BONUS, kind, s, claims))
                else:
                    future_kind = "fetch_future" if kind == "fetch_onion" else kind
                    tasks.append(_Task(TIER_FUTURE_ONION - cost, future_kind, s, claims))
        return tasks


# ---------------------------------------------------------------------------------------------- rollouts


class RolloutReport(TypedDict):
    """What ``scripted_rollout`` returns."""

    scores: list[int]  # per game, the team's sparse score (sum of both chefs' sparse rewards)
    soups: list[int]  # per game, soups delivered
    first_delivery: list[int | None]  # per game, the step index whose transition delivered the first soup
    total: int  # all games' scores summed
    mean: float  # mean score per game


def scripted_rollout(
    layout: Layout | str,
    *,
    steps: int,
    batch: int = 1,
    epsilon: float = 0.0,
    seed: int = 0,
    state: State | None = None,
) -> RolloutReport:
    """Play ``batch`` games of ``steps`` steps with a ``ScriptedPair`` and report the team's sparse scores.

    Games start from ``initial_state`` (or from a copy of ``state``, whose batch size then wins) and are played
    with ``core.sim.dynamics.step``; see ``RolloutReport`` for what comes back.
    """
    layout = load_layout(layout) if isinstance(layout, str) else layout
    current = initial_state(layout, batch) if state is None else state.clone()
    batch = current.batch_size
    pair = ScriptedPair(layout, epsilon=epsilon, seed=seed)
    scores = torch.zeros(batch, dtype=torch.long)
    first: list[int | None] = [None] * batch
    for t in range(steps):
        current, sparse, _ = step(layout, current, pair.act(current))
        team = sparse.sum(1).cpu()
        scores += team
        for b in torch.nonzero(team > 0).flatten().tolist():
            if first[b] is None:
                first[b] = t
    score_list = scores.tolist()
    return RolloutReport(
        scores=score_list,
        soups=[s // DELIVERY_REWARD for s in score_list],
        first_delivery=first,
        total=int(sum(score_list)),
        mean=float(sum(score_list)) / batch,
    )


__all__ = ["RolloutReport", "ScriptedPair", "scripted_rollout"]
