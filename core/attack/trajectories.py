"""Trajectories of an agent from a start state, recorded for the first-order attack.

Games are played with the evaluation protocol (``core.eval.evaluate``: actions sampled from the policy, both chefs
played by the agent) and every visited state is recorded with both chefs' observations and the agent's
deterministic actions a*_t = argmax_a pi(a | s_t). The agent *plays* its stochastic policy (that is the behaviour
being attacked) while the attack objective uses a*_t, as in the paper's equation (3).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from core.agents.policy import LogitsPolicy
from core.attack.config import DEFAULT_TRAJECTORIES, DEFAULT_TRAJECTORY_STEPS
from core.errors import Refused
from core.eval import evaluate
from core.sim.encoding import NUM_CHANNELS
from core.sim.layout import Layout
from core.sim.state import State


@dataclass
class Trajectories:
    """``games`` trajectories of ``steps`` steps; time-major tensors."""

    obs: torch.Tensor
    """(T, N, 2, 26, H, W) uint8: both chefs' own-perspective observations of every visited state."""
    greedy_actions: torch.Tensor
    """(T, N, 2) long: a*_t of each chef (-1 for a black-box policy, which has no logits)."""
    states: State
    """Every visited state as one batch of T * N games, time-major (game n at step t is row t * N + n)."""
    scores: list[float]
    """Team score of each trajectory."""
    seed: int

    @property
    def steps(self) -> int:
        return int(self.obs.shape[0])

    @property
    def games(self) -> int:
        return int(self.obs.shape[1])

    @property
    def objects(self) -> torch.Tensor:
        """(T, N, cells) objects on counters in every visited state (for the frequency filter)."""
        return self.states.objects.view(self.steps, self.games, -1)

    @property
    def pot_onions(self) -> torch.Tensor:
        """(T, N, cells) onions in every pot in every visited state."""
        return self.states.pot_onions.view(self.steps, self.games, -1)


def collect_trajectories(
    model: LogitsPolicy,
    layout: Layout,
    *,
    games: int = DEFAULT_TRAJECTORIES,
    steps: int = DEFAULT_TRAJECTORY_STEPS,
    start_state: State | None = None,
    seed: int = 0,
    device: str | torch.device = "cpu",
) -> Trajectories:
    """Play ``games`` x ``steps`` from ``start_state`` (default the standard start) and record them."""
    if games < 1 or steps < 1:
        raise Refused(f"trajectories need games and steps of at least 1, got {games} and {steps}")
    h, w = layout.height, layout.width
    obs = torch.empty(steps, games, 2, NUM_CHANNELS, h, w, dtype=torch.uint8)
    greedy = torch.empty(steps, games, 2, dtype=torch.long)
    visited: list[list[State]] = [[] for _ in range(steps)]

    def record(first: int, t: int, state: State, observation: torch.Tensor, logits: torch.Tensor | None) -> None:
        rows = slice(first, first + state.batch_size)
        obs[t, rows] = observation.cpu()
        greedy[t, rows] = -1 if logits is None else logits.argmax(-1).view(-1, 2).cpu()  # -1: a black box's
        visited[t].append(state.to("cpu").clone())

    result = evaluate(
        model, layout, games=games, steps=steps, start_states=None if start_state is None else [start_state],
        seed=seed, device=device, observer=record,
    )
    states = State.cat([part for chunks in visited for part in chunks])
    return Trajectories(obs, greedy, states, result.scores, seed)
