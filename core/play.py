"""A person plays one chef beside an agent, one tick at a time: the game engine of "play it yourself".

``HumanGame`` has no threads, clocks or I/O: whoever drives it (the dashboard's tick loop, a test, a benchmark) calls
``step(human_action)`` once per tick and gets the frame to draw. Each step goes through the shared rollout loop with
a ``HumanSeat``, a ``Policy`` whose one chef plays what the person pressed and whose other chef is the agent; the game
is recorded as evaluation records its games (``core.eval.Recording``), so it is stored and replayed the same way.
Deterministic for a seed: a logits agent's actions are sampled by the evaluation protocol's seeded ``ActionSampler``.
"""

from __future__ import annotations

import time
from typing import Any

import torch

from core.agents.policy import ActionSampler, LogitsPolicy, Policy, Sampler
from core.agents.rollout import observation_buffer, rollout
from core.errors import Refused
from core.eval import Recording
from core.sim.constants import NUM_CHEFS, Action
from core.sim.encoding import encode
from core.sim.layout import Layout
from core.sim.render import frame_json
from core.sim.state import State

HUMAN_ACTIONS = {"up": Action.NORTH, "down": Action.SOUTH, "right": Action.EAST, "left": Action.WEST,
                 "stay": Action.STAY, "interact": Action.INTERACT}
"""The names a person's key presses arrive as (arrow keys and space), and the chef action each one is."""
ACTION_NAMES = {int(action): name for name, action in HUMAN_ACTIONS.items()}


def human_action(action: int | str) -> int:
    """The ``Action`` index of a key-press name (``up``, ``down``, ``left``, ``right``, ``stay``, ``interact``) or
    of an action index 0..5; ``Refused`` naming the choices otherwise."""
    if isinstance(action, str) and action in HUMAN_ACTIONS:
        return int(HUMAN_ACTIONS[action])
    if isinstance(action, int) and not isinstance(action, bool) and action in ACTION_NAMES:
        return action
    raise Refused(f"unknown action {action!r}; choose from {', '.join(HUMAN_ACTIONS)}")


class HumanSeat:
    """A one-game ``Policy``: chef ``human_index`` plays ``human_action`` (set before each step), the agent plays the
    other chef. A logits agent computes only its own chef's logits; any other policy plays both and keeps its chef."""

    def __init__(self, agent: Policy, human_index: int) -> None:
        self.agent, self.human_index = agent, human_index
        self.agent_index = 1 - human_index
        self.observes = agent.observes
        self.human_action = int(Action.STAY)
        self.agent_seconds = 0.0
        """How long the agent took to choose its action in the last step."""

    def check(self, layout: Layout) -> None:
        self.agent.check(layout)

    def to(self, device: torch.device | str) -> HumanSeat:
        self.agent = self.agent.to(device)
        return self

    def reset(self) -> None:
        self.agent.reset()

    def act(self, state: State, obs: torch.Tensor | None, sample: Sampler) -> torch.Tensor:
        if state.batch_size != 1:
            raise Refused(f"a person plays one game at a time, got a batch of {state.batch_size}")
        started = time.perf_counter()
        if isinstance(self.agent, LogitsPolicy) and obs is not None:
            mine = sample(self.agent.logits(obs[:, self.agent_index]))
        else:
            mine = self.agent.act(state, obs, sample)[:, self.agent_index]
        self.agent_seconds = time.perf_counter() - started
        actions = torch.full((1, NUM_CHEFS), self.human_action, dtype=torch.long, device=state.device)
        actions[:, self.agent_index] = mine.to(torch.long)
        return actions


class HumanGame:
    """One game of ``steps`` steps from ``start_state``: a person plays chef ``human_index``, ``policy`` the other.

    ``step(action)`` plays one tick and returns its frame (``frame``: ``core.sim.render.frame_json`` with the score
    so far); ``recording`` holds the game as played (states, rewards, joint actions) for storing; ``agent_ms`` and
    ``tick_ms`` how long the agent's action and the whole tick took, per tick.
    """

    def __init__(self, layout: Layout, start_state: State, policy: Policy, *, human_index: int, steps: int,
                 seed: int = 0, greedy: bool = False, device: str | torch.device = "cpu") -> None:
        if human_index not in (0, 1):
            raise Refused(f"human_index is the chef the person plays, 0 or 1, got {human_index!r}")
        if steps < 1:
            raise Refused(f"steps must be at least 1, got {steps}")
        if start_state.batch_size != 1:
            raise Refused(f"the start state must be a single game, got a batch of {start_state.batch_size}")
        policy.check(layout)
        self.layout, self.steps, self.seed, self.human_index = layout, steps, seed, human_index
        self.seat = HumanSeat(policy.to(device), human_index)
        self.seat.reset()
        self.sampler = ActionSampler(greedy=greedy, generator=torch.Generator(device="cpu").manual_seed(seed))
        self.start_state = start_state.to(device).clone()
        self.state = self.start_state
        self.recording = Recording([], [])
        self.obs = observation_buffer(layout, 1, device) if self.seat.observes else None
        self.agent_ms: list[float] = []
        self.tick_ms: list[float] = []

    @property
    def t(self) -> int:
        """Steps played so far."""
        return len(self.recording.rewards)

    @property
    def done(self) -> bool:
        return self.t >= self.steps

    @property
    def score(self) -> int:
        """The team's score so far (20 a delivered soup)."""
        return sum(self.recording.rewards)

    def frame(self) -> dict[str, Any]:
        """The current state as a JSON frame, with the score so far and the step count."""
        return {**frame_json(self.layout, self.state), "score_so_far": self.score, "step": self.t,
                "steps": self.steps}

    def step(self, action: int | str = "stay") -> dict[str, Any]:
        """Play one tick: the person's ``action`` (a key-press name or an ``Action``) and the agent's; the new frame."""
        if self.done:
            raise Refused(f"the game is over: all {self.steps} steps are played")
        self.seat.human_action = human_action(action)
        started = time.perf_counter()
        with torch.inference_mode():
            self.state = rollout(self.layout, self.seat, self.state, steps=1, horizon=self.steps,
                                 sample=self.sampler, hook=self._record, obs=self.obs)
        self.tick_ms.append(1000 * (time.perf_counter() - started))
        self.agent_ms.append(1000 * self.seat.agent_seconds)
        if self.done:
            self.recording.end(self.state)
        return self.frame()

    def _record(self, _t: int, before: State, _obs: torch.Tensor | None, actions: torch.Tensor,
                sparse: torch.Tensor, _shaped: torch.Tensor) -> None:
        self.recording.add(before, actions, sparse)

    def warm_up(self) -> None:
        """One untimed forward pass of a logits agent on the start state (its random stream untouched), so the first
        tick does not pay for lazy initialisation (a first pass in a thread takes hundreds of milliseconds)."""
        agent = self.seat.agent
        if self.obs is not None and isinstance(agent, LogitsPolicy):
            with torch.inference_mode():
                encode(self.layout, self.state, horizon=self.steps, out=self.obs)
                agent.logits(self.obs[:, self.seat.agent_index])

    def human_actions(self) -> list[int]:
        """The person's action of every step played."""
        return [joint[self.human_index] for joint in self.recording.actions]


__all__ = ["ACTION_NAMES", "HUMAN_ACTIONS", "HumanGame", "HumanSeat", "human_action"]
