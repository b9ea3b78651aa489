"""The scripted pair's records: a candidate task, one game's state as plain values, and a game's memory."""

from __future__ import annotations

import random
from collections.abc import Hashable
from dataclasses import dataclass, field, fields


@dataclass
class Task:
    """A candidate job for one chef: walk to ``target`` and interact, scored ``tier - cost``."""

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


@dataclass
class Memory:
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
        fresh = Memory(rng=self.rng)
        for f in fields(self):
            setattr(self, f.name, getattr(fresh, f.name))


@dataclass
class Game:
    """One game's state, as plain Python values."""

    pos: list[int]
    ori: list[int]
    held: list[int]
    counter_objects: dict[int, int]  # counter cell -> Obj, for the counters a chef can reach
    pots: dict[int, tuple[int, int]]  # pot cell -> (onions, tick), for the pots a chef can reach

