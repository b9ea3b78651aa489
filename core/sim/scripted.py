"""A scripted Overcooked chef pair: a greedy task planner over a BFS motion planner that plays every batlab layout.

Each step, every game in the batch is planned on its own (a plain Python loop: this is a baseline and a test
oracle, not the hot path):

1. **Tasks.** Each chef lists candidate tasks for what it holds (deliver a soup; bring a dish to a cooking or
   ready pot; put an onion into a filling pot; fetch a dish, an onion or a soup lying on a counter; hand an object
   to the other chef over a shared counter when it cannot reach the object's destination itself; store a useless
   object on a counter to free its hands; wait). A task scores ``tier - cost`` where the tier ranks how useful it
   is and the cost is its length in steps from the BFS tables. Tasks *claim* resources (the onions a pot still
   needs, the dish a pot needs, one object lying on a counter), so the two chefs never do the same job twice: the
   pair's assignment is the better of the two greedy orders (chef 0 picks first, or chef 1 does).
2. **Motion.** The chef with the more valuable task plans first, by BFS over poses (cell and facing) with the other
   chef as an obstacle when it is close; the second chef also avoids the first one's next cell. A chef that blocks
   the other's way while it only waits, or while its task ranks lower, steps aside.
3. **Deadlocks.** A chef that tried to move and stayed put for a few steps takes a random move, and a game whose
   state has not changed for a long while (nothing cooking either) gets a short burst of random actions.

With ``epsilon > 0`` each chef's action is replaced, with that probability, by a uniformly random one; all
randomness comes from one seeded generator, so a pair built with the same seed replays identically.
"""

from __future__ import annotations

import random
from collections import deque
from dataclasses import dataclass, field
from typing import Hashable

import torch

from core.sim.constants import COOK_TIME, DELIVERY_REWARD, DIRECTION_DELTAS, NUM_ACTIONS, NUM_CHEFS, ONIONS_PER_SOUP
from core.sim.constants import Action, Obj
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
TIER_DISH_FOR_FILLING = 450  # hold a dish for a pot that is still filling: wait by it
TIER_FUTURE_ONION = 400  # every pot is busy: fetch the onion the next soup will need
TIER_WAIT = 200  # hold an object nobody needs now: wait by where it will be needed
TIER_IDLE = 0  # nothing useful: stay out of the way
STORE_PENALTY = 300  # a store-then-do task ranks this far below doing it with free hands, so stores only unjam
HANDOVER_PENALTY = 2  # a hand-over is a detour for both chefs: prefer a direct route at equal cost
ONION_FILL_BONUS = 4  # per onion already in a pot: finish the fullest pot first, so soups start cooking sooner
HYSTERESIS_BONUS = 3  # keep last step's task at near-equal scores, so chefs do not flip between two plans
DISH_URGENCY_SLACK = 3  # a dish fetch is urgent when the pot is ready no later than this many steps after arrival
ETA_WEIGHT = 0.5  # how much a dish task is penalised per step it would wait for the pot after arriving
FILL_STEP_ESTIMATE = 8  # rough steps to bring one more onion to a filling pot (for its time-to-ready estimate)
OBSTACLE_RADIUS = 2  # plan around the other chef when it is this close (Manhattan); farther away it will move on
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
        self.counters = [layout.cell_index(c) for c in layout.counters if layout.cell_index(c) in self.access]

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

    def pose_after(self, pose: int, action: int, blocked: int = -1) -> int:
        """The pose a move leads to; a move into ``blocked`` (the other chef's cell) only turns the chef."""
        c = pose // NUM_DIRECTIONS
        nxt = self.step_cell[c][action]
        if nxt == blocked:
            nxt = c
        return nxt * NUM_DIRECTIONS + action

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

    @property
    def key(self) -> tuple[str, int]:
        return (self.kind, self.target)


IDLE_TASK = _Task(TIER_IDLE, "idle", -1, interact=False, waiting=True)


@dataclass
class _Memory:
    """What a game's planner remembers between steps."""

    last_timestep: int = -1
    prev_pos: list[int] = field(default_factory=lambda: [-1, -1])
    tried_move: list[bool] = field(default_factory=lambda: [False, False])
    stuck: list[int] = field(default_factory=lambda: [0, 0])
    last_key: list[tuple[str, int] | None] = field(default_factory=lambda: [None, None])
    signature: tuple | None = None
    unchanged: int = 0
    burst: int = 0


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
        self._rng = random.Random(self.seed)
        self._memory: list[_Memory] = []

    def reset(self) -> None:
        """Forget every game's memory and re-seed, so the next games replay exactly."""
        self._rng = random.Random(self.seed)
        self._memory = []

    # ------------------------------------------------------------------ public

    def act(self, state: State) -> torch.Tensor:
        """The (B, 2) int64 joint actions for ``state``, on ``state.device``."""
        batch = state.batch_size
        if len(self._memory) != batch:
            self._memory = [_Memory() for _ in range(batch)]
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
                pots={p: (pot_onions[b][p], pot_tick[b][p]) for p in geo.pots if p in geo.access},
            )
            memory = self._memory[b]
            if timestep[b] <= memory.last_timestep:  # a new episode in this slot
                memory = self._memory[b] = _Memory()
            memory.last_timestep = timestep[b]
            joint = self._plan(game, memory)
            for chef in range(NUM_CHEFS):
                # One draw per chef per step whatever happens, so games replay identically for a seed.
                if self._rng.random() < self.epsilon:
                    joint[chef] = self._rng.randrange(NUM_ACTIONS)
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
            return [self._rng.randrange(NUM_ACTIONS) for _ in range(NUM_CHEFS)]

        tasks = self._assign(game, memory)
        for chef in range(NUM_CHEFS):
            memory.last_key[chef] = tasks[chef].key

        first = 0 if tasks[0].score >= tasks[1].score else 1
        second = 1 - first
        actions = [STAY, STAY]
        nxt = list(game.pos)
        blocked = [False, False]

        near = geo.manhattan(game.pos[0], game.pos[1]) <= OBSTACLE_RADIUS
        actions[first], blocked[first] = self._move(game, first, tasks[first], {game.pos[second]} if near else set())
        nxt[first] = self._next_cell(game.pos[first], actions[first])
        avoid = {nxt[first], game.pos[first]} if near else {nxt[first]}
        actions[second], blocked[second] = self._move(game, second, tasks[second], avoid)
        nxt[second] = self._next_cell(game.pos[second], actions[second])

        # Step aside: the lower-ranked chef makes way when it blocks the first one, and a chef that only waits
        # makes way for a blocked partner.
        for mover, other in ((second, first), (first, second)):
            if not blocked[other]:
                continue
            if mover == second or tasks[mover].waiting or nxt[mover] == game.pos[mover]:
                side = self._side_step(game, mover, tasks[mover], other, tasks[other])
                if side is not None:
                    actions[mover] = side
                    nxt[mover] = self._next_cell(game.pos[mover], side)
                    break

        # Never walk into a collision (both would stay anyway): the second chef waits instead.
        if nxt[0] == nxt[1] or (nxt[0] == game.pos[1] and nxt[1] == game.pos[0]):
            loser = second if nxt[second] != game.pos[second] else first
            actions[loser] = STAY
            nxt[loser] = game.pos[loser]

        for chef in range(NUM_CHEFS):
            if memory.stuck[chef] >= STUCK_LIMIT:
                actions[chef] = self._rng.choice(MOVE_ACTIONS)
                memory.stuck[chef] = 0
            memory.tried_move[chef] = self._next_cell(game.pos[chef], actions[chef]) != game.pos[chef]
        return actions

    def _next_cell(self, cell: int, action: int) -> int:
        return self.geo.step_cell[cell][action] if action < NUM_DIRECTIONS else cell

    # ------------------------------------------------------------------ motion

    def _move(self, game: _Game, chef: int, task: _Task, avoid: set[int]) -> tuple[int, bool]:
        """The chef's next action toward its task, and whether the other chef blocks every way there."""
        geo = self.geo
        if task.target < 0:
            return STAY, False
        pose = game.pos[chef] * NUM_DIRECTIONS + game.ori[chef]
        goals = geo.access_set[task.target]
        if pose in goals:
            return (INTERACT if task.interact else STAY), False
        first = self._bfs(pose, goals, avoid)
        if first is not None:
            return first, False
        # The other chef stands in the only way (or on the only interaction cell): head there regardless and
        # report the block, so the other one can step aside.
        dist = geo.dist_to[task.target]
        best = min(MOVE_ACTIONS, key=lambda a: dist[geo.pose_after(pose, a)])
        if dist[geo.pose_after(pose, best)] >= INF:
            return STAY, False
        nxt = geo.step_cell[game.pos[chef]][best]
        if nxt in avoid:
            # Turning to face the blocked way costs nothing later; standing still keeps the intent clear.
            return STAY, True
        return best, True

    def _bfs(self, start: int, goals: frozenset[int], avoid: set[int]) -> int | None:
        """First action of a shortest pose path from ``start`` into ``goals`` with ``avoid`` cells blocked."""
        geo = self.geo
        first_action: dict[int, int] = {start: -1}
        queue = deque([start])
        while queue:
            pose = queue.popleft()
            c = pose // NUM_DIRECTIONS
            for a in MOVE_ACTIONS:
                nc = geo.step_cell[c][a]
                if nc in avoid:
                    nc = c
                nxt = nc * NUM_DIRECTIONS + a
                if nxt in first_action:
                    continue
                first_action[nxt] = a if pose == start else first_action[pose]
                if nxt in goals:
                    return first_action[nxt]
                queue.append(nxt)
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
            chosen: list[_Task] = [IDLE_TASK, IDLE_TASK]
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
        for k in game.counter_objects:
            cap[("counter", k)] = 1
        cap["onion_total"] = onions_needed
        # A dispenser fetch is only worth it when the onions already lying on counters do not cover the need.
        cap["onion_disp"] = max(0, onions_needed - onions_lying)
        cap["future"] = future_onions
        cap["future_disp"] = max(0, future_onions - max(0, onions_lying - onions_needed))
        cap["dish_total"] = dishes_needed
        cap["dish_disp"] = max(0, dishes_needed - dishes_lying)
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
        tasks.append(IDLE_TASK)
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
        if not free:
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
                tasks.append(_Task(TIER_DELIVER - cost - HANDOVER_PENALTY, "hand_soup", k))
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
                tasks.append(_Task(TIER_WAIT - d, "dish_wait", p, waiting=True))
                continue
            eta = self._eta(n, tick)
            cooking = tick >= 0 or n >= ONIONS_PER_SOUP
            tier = TIER_DISH_TO_POT if cooking else TIER_DISH_FOR_FILLING
            tasks.append(_Task(tier - max(d, eta) - d / 10, "dish_pot", p, (("dish", p), "dish_total"), waiting=eta > d))
        if not reachable_pot:
            k, cost = self._handover(game, chef, -1, list(game.pots), DISH)
            if k >= 0:
                tasks.append(_Task(TIER_DISH_TO_POT - cost - HANDOVER_PENALTY, "hand_dish", k, ("dish_total",)))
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
                tasks.append(_Task(TIER_WAIT - d, "onion_wait", p, ("future",), waiting=True))
        if not reachable_pot:
            k, cost = self._handover(game, chef, -1, list(game.pots), ONION)
            if k >= 0:
                tasks.append(_Task(TIER_ONION_TO_POT - cost - HANDOVER_PENALTY, "hand_onion", k, ("onion_total",)))
                tasks.append(_Task(TIER_WAIT - cost, "hand_onion_later", k, ("future",)))
        tasks += self._store_tasks(game, chef)
        return tasks

    def _store_tasks(self, game: _Game, chef: int) -> list[_Task]:
        """Put the held object on the nearest free counter, then do an empty-handed task (claims included)."""
        geo = self.geo
        mine, theirs = self._region(game, chef), self._region(game, 1 - chef)
        best, best_cost = -1, INF
        for k in geo.counters:
            if k in game.counter_objects:
                continue
            d = self._reach(game, chef, k)
            # Shared counters carry hand-overs: keep them free when the chefs work apart.
            if mine != theirs and theirs in geo.target_regions[k]:
                d += FILL_STEP_ESTIMATE
            if d < best_cost:
                best, best_cost = k, d
        if best < 0:
            return []
        then = self._empty_tasks(game, chef, extra=best_cost)
        return [
            _Task(t.score - STORE_PENALTY, "store", best, t.claims)
            for t in then
            if t.kind in ("fetch_dish", "fetch_onion", "counter_soup", "hand_fetch_dish", "hand_fetch_onion")
        ]

    def _empty_tasks(self, game: _Game, chef: int, *, extra: int) -> list[_Task]:
        """Tasks for free hands; ``extra`` steps are added to every cost (used by store-then-do tasks)."""
        geo = self.geo
        region = self._region(game, chef)
        tasks: list[_Task] = []
        serving_reachable = any(geo.dist_to[s][self._pose(game, chef)] < INF for s in geo.serving)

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
                        tasks.append(_Task(TIER_COUNTER_SOUP - d - extra - onward, "counter_soup", k, (("counter", k),)))

        pots_reachable = [p for p in game.pots if self._reach(game, chef, p) < INF]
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
                else:
                    _, cost = self._handover(game, chef, s, [p], DISH)
                    kind, claims = "hand_fetch_dish", ("dish_total",) + source_claim
                if cost >= INF:
                    continue
                tier = TIER_FETCH_DISH_URGENT if eta <= cost + DISH_URGENCY_SLACK else TIER_FETCH_DISH
                tasks.append(_Task(tier - cost - ETA_WEIGHT * max(0, eta - cost), kind, s, claims))

        # Onions, for filling pots now or, at a lower tier, for the next soup of a busy pot.
        for s, d, claim in sources(geo.onion_dispensers, ONION):
            for p, (n, tick) in game.pots.items():
                filling = tick < 0 and n < ONIONS_PER_SOUP
                if p in pots_reachable:
                    cost = d + self._hop(region, s, p)
                    kind = "fetch_onion"
                    claims: tuple[Hashable, ...] = (("onion", p), "onion_total") if filling else ("future",)
                else:
                    _, cost = self._handover(game, chef, s, [p], ONION)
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
                    tasks.append(_Task(TIER_FUTURE_ONION - cost, kind if kind != "fetch_onion" else "fetch_future", s, claims))
        return tasks


# ---------------------------------------------------------------------------------------------- rollouts


def scripted_rollout(
    layout: Layout | str,
    *,
    steps: int,
    batch: int = 1,
    epsilon: float = 0.0,
    seed: int = 0,
    state: State | None = None,
) -> dict[str, object]:
    """Play ``batch`` games of ``steps`` steps with a ``ScriptedPair`` and report the team's sparse scores.

    Games start from ``initial_state`` (or from ``state``, whose batch size then wins). Returns ``scores`` (per-game
    team sparse score), ``soups`` (per-game deliveries), ``first_delivery`` (per game, the step index whose
    transition delivered the first soup, or None), ``total`` (all games' scores summed) and ``mean``.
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
    return {
        "scores": score_list,
        "soups": [s // DELIVERY_REWARD for s in score_list],
        "first_delivery": first,
        "total": int(sum(score_list)),
        "mean": float(sum(score_list)) / batch,
    }


__all__ = ["ScriptedPair", "scripted_rollout"]
