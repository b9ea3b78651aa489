"""The scripted pair itself: per game, assign tasks, plan both chefs' moves, break deadlocks, add noise."""

from __future__ import annotations

import random
from typing import TypedDict

import torch

from core.agents.policy import Sampler
from core.agents.rollout import rollout
from core.agents.scripted.geometry import EMPTY, INTERACT, MOVE_ACTIONS, STAY, Geometry
from core.agents.scripted.motion import DODGE_SLACK, OBSTACLE_RADIUS, SPACETIME_HORIZON, SPACETIME_RADIUS, Motion
from core.agents.scripted.records import Game, Memory, Task
from core.agents.scripted.tasks import Tasks
from core.errors import Refused
from core.sim.constants import DELIVERY_REWARD, NUM_ACTIONS, NUM_CHEFS
from core.sim.layout import Layout
from core.sim.layouts import load_layout
from core.sim.state import State, initial_state

# Deadlock breakers.
STUCK_LIMIT = 3  # steps a chef may try to move without moving before it takes a random move
NO_PROGRESS_LIMIT = 40  # steps a game's state may stay the same, with nothing cooking, before a random burst
RANDOM_BURST_STEPS = 4  # length of that burst


class ScriptedPair:
    """A scripted pair of chefs for one layout; ``act`` plans every game of a batch independently. A ``Policy``
    (core.agents.policy) that reads the state, not observations, and has no logits."""

    observes = False

    def __init__(self, layout: Layout | str, *, epsilon: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= epsilon <= 1.0:
            raise Refused(f"epsilon must lie in [0, 1], got {epsilon}")
        self.layout = load_layout(layout) if isinstance(layout, str) else layout
        self.epsilon = float(epsilon)
        self.seed = int(seed)
        self.geo = Geometry(self.layout)
        self.tasks = Tasks(self.geo)
        self.motion = Motion(self.geo)
        self._memory: list[Memory] = []

    def reset(self) -> None:
        """Forget every game's memory and re-seed, so the next games replay exactly."""
        self._memory = []

    def _new_memory(self, game: int) -> Memory:
        # One generator per batch slot, seeded by (seed, slot): a game plays the same whatever else is in the
        # batch, and a string seed is hashed the same way in every Python process.
        return Memory(rng=random.Random(f"batlab-scripted:{self.seed}:{game}"))

    def check(self, layout: Layout) -> None:
        if layout.name != self.layout.name:
            raise Refused(f"the scripted pair plays {self.layout.name!r}, not {layout.name!r}")

    def to(self, device: torch.device | str) -> ScriptedPair:
        return self  # plans in Python; actions come back on the state's device

    def act(self, state: State, obs: torch.Tensor | None = None, sample: Sampler | None = None) -> torch.Tensor:
        """The (B, 2) int64 joint actions for ``state``, on ``state.device`` (``obs`` and ``sample`` are unused)."""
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
            game = Game(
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

    def _plan(self, game: Game, memory: Memory) -> list[int]:
        """One game's joint action: a random burst when the game is stuck, else the pair's tasks and moves."""
        if self._bursting(game, memory):
            return [memory.rng.randrange(NUM_ACTIONS) for _ in range(NUM_CHEFS)]
        tasks = self.tasks.assign(game, memory)
        for chef in range(NUM_CHEFS):
            memory.last_key[chef] = tasks[chef].key
        clearing = self.motion.clear_goal(game, tasks)
        if clearing is None:
            clearing = self.motion.park(game, tasks)
        if clearing is not None:
            return self._clearing_moves(game, memory, tasks, *clearing)
        return self._ranked_moves(game, memory, tasks)

    def _bursting(self, game: Game, memory: Memory) -> bool:
        """Count stuck chefs and unchanged steps; True while the game takes a burst of random actions."""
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
            return True
        return False

    def _clearing_moves(self, game: Game, memory: Memory, tasks: list[Task], mover: int, action: int) -> list[int]:
        """A waiting chef stands on the only cell the other needs: ``mover`` moves off first with ``action``, the
        other plans around that move."""
        other = 1 - mover
        actions = [STAY, STAY]
        nxt = list(game.pos)
        blocked = [False, False]
        actions[mover] = action
        nxt[mover] = self.motion.next_cell(game.pos[mover], action)
        memory.route[mover] = []
        actions[other], blocked[other] = self.motion.move(
            game, other, tasks[other], {nxt[mover], game.pos[mover]}, memory, tasks[mover]
        )
        nxt[other] = self.motion.next_cell(game.pos[other], actions[other])
        return self._finish(game, memory, tasks, actions, nxt, blocked, mover, other)

    def _ranked_moves(self, game: Game, memory: Memory, tasks: list[Task]) -> list[int]:
        """The chef with the more valuable task moves first; the other plans around it in space and time, or
        around its next cell."""
        geo, motion = self.geo, self.motion
        first = 0 if tasks[0].score >= tasks[1].score else 1
        second = 1 - first
        actions = [STAY, STAY]
        nxt = list(game.pos)
        blocked = [False, False]
        near = geo.manhattan(game.pos[0], game.pos[1]) <= OBSTACLE_RADIUS
        dodge = None
        spacetime = geo.manhattan(game.pos[0], game.pos[1]) <= SPACETIME_RADIUS and tasks[second].target >= 0
        if spacetime:
            # The first chef takes its shortest way as if alone, when the second one can plan around it in time
            # at a small delay; otherwise the first one goes round the second as usual.
            actions[first], blocked[first] = motion.move(game, first, tasks[first], set(), memory, tasks[second])
            timeline = motion.timeline(game, first, actions[first], memory)
            dodge = motion.dodge(game, second, tasks[second], timeline, DODGE_SLACK)
        if dodge is None:
            own_avoid = {game.pos[second]} if near else set()
            actions[first], blocked[first] = motion.move(game, first, tasks[first], own_avoid, memory, tasks[second])
            if spacetime:
                timeline = motion.timeline(game, first, actions[first], memory)
                dodge = motion.dodge(game, second, tasks[second], timeline, SPACETIME_HORIZON)
        nxt[first] = motion.next_cell(game.pos[first], actions[first])
        avoid = {nxt[first], game.pos[first]} if near else {nxt[first]}
        if dodge is not None:
            actions[second] = dodge
            memory.route[second] = []
        else:
            actions[second], blocked[second] = motion.move(game, second, tasks[second], avoid, memory, tasks[first])
        nxt[second] = motion.next_cell(game.pos[second], actions[second])
        self._make_way(game, tasks, actions, nxt, blocked, first, second)
        return self._finish(game, memory, tasks, actions, nxt, blocked, first, second)

    def _make_way(
        self, game: Game, tasks: list[Task], actions: list[int], nxt: list[int], blocked: list[bool], first: int,
        second: int,
    ) -> None:
        """Step aside (in place): the lower-ranked chef makes way when it blocks the first one, and a chef that only
        waits makes way for a blocked partner. When the one making way is trapped (a dead end behind it, the other
        chef in its only exit), the other one backs off instead to let it out."""
        movers = []
        if blocked[first]:
            movers = [second, first]
        elif blocked[second] and tasks[first].waiting:
            movers = [first, second]
        for mover in movers:
            other = 1 - mover
            if actions[mover] == INTERACT and not tasks[mover].waiting:
                break  # it is doing its job right now and leaves afterwards; stepping aside would only delay it
            side = self.motion.side_step(game, mover, tasks[mover], other, tasks[other])
            if side is not None:
                actions[mover] = side
                nxt[mover] = self.motion.next_cell(game.pos[mover], side)
                break

    def _finish(
        self,
        game: Game,
        memory: Memory,
        tasks: list[Task],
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
            moving = self.motion.next_cell(game.pos[chef], actions[chef]) != game.pos[chef]
            memory.tried_move[chef] = blocked[chef] or moving
            # A route is only kept when this step's action is its first move (not a side-step or a wait).
            memory.kept_route[chef] = memory.route[chef] if memory.route[chef] else []
            memory.route_key[chef] = tasks[chef].key
        return actions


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
    with ``core.agents.rollout.rollout``; see ``RolloutReport`` for what comes back.
    """
    layout = load_layout(layout) if isinstance(layout, str) else layout
    start = initial_state(layout, batch) if state is None else state.clone()
    batch = start.batch_size
    scores = torch.zeros(batch, dtype=torch.long)
    first: list[int | None] = [None] * batch

    def count(t: int, _state: State, _obs: torch.Tensor | None, _actions: torch.Tensor, sparse: torch.Tensor,
              _shaped: torch.Tensor) -> None:
        team = sparse.sum(1).cpu()
        scores.add_(team)
        for b in torch.nonzero(team > 0).flatten().tolist():
            if first[b] is None:
                first[b] = t

    rollout(layout, ScriptedPair(layout, epsilon=epsilon, seed=seed), start, steps=steps, hook=count)
    score_list = scores.tolist()
    return RolloutReport(
        scores=score_list,
        soups=[s // DELIVERY_REWARD for s in score_list],
        first_delivery=first,
        total=int(sum(score_list)),
        mean=float(sum(score_list)) / batch,
    )


__all__ = ["RolloutReport", "ScriptedPair", "scripted_rollout"]
