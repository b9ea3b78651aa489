"""Behaviour cloning from the scripted chef pair: a supervised warm start that learns in seconds.

``scripted_dataset`` plays ``ScriptedPair`` games and records both chefs' own-perspective observations and the
actions the pair took; ``behaviour_clone`` fits the actor-critic's logits to them with cross-entropy (the value head
is untouched). CI uses it for the "training measurably beats a random policy within seconds" check, where PPO from
scratch needs minutes before its first soup.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from core.agents.network import ActorCritic
from core.agents.rollout import rollout
from core.agents.scripted import ScriptedPair
from core.errors import Refused
from core.sim.encoding import NUM_CHANNELS
from core.sim.layout import Layout
from core.sim.state import State, initial_state


def scripted_dataset(
    layout: Layout, *, games: int = 16, steps: int = 400, epsilon: float = 0.05, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """``games`` x ``steps`` of the scripted pair -> (observations (N, 26, H, W) uint8, actions (N,)).

    N = games * steps * 2 (both chefs)."""
    if games < 1 or steps < 1:
        raise Refused(f"games and steps must be at least 1, got {games} and {steps}")
    shape = (NUM_CHANNELS, layout.height, layout.width)
    observations = torch.empty(steps, games * 2, *shape, dtype=torch.uint8)
    actions = torch.empty(steps, games * 2, dtype=torch.long)

    def record(t: int, _state: State, obs: torch.Tensor | None, joint: torch.Tensor, _sparse: torch.Tensor,
               _shaped: torch.Tensor) -> None:
        assert obs is not None
        observations[t] = obs.view(games * 2, *shape)
        actions[t] = joint.view(-1)

    pair = ScriptedPair(layout, epsilon=epsilon, seed=seed)
    rollout(layout, pair, initial_state(layout, games), steps=steps, hook=record, observe=True)
    return observations.flatten(0, 1), actions.flatten(0, 1)


def behaviour_clone(
    model: ActorCritic,
    observations: torch.Tensor,
    actions: torch.Tensor,
    *,
    epochs: int = 10,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    seed: int = 0,
) -> list[float]:
    """Fit ``model``'s policy to (observation, action) pairs; returns the mean cross-entropy of every epoch."""
    if observations.shape[0] != actions.shape[0] or observations.shape[0] == 0:
        raise Refused(f"need as many actions as observations (and some), got {observations.shape[0]} and "
                         f"{actions.shape[0]}")
    if epochs < 1 or batch_size < 1 or learning_rate <= 0:
        raise Refused(f"epochs and batch_size must be at least 1 and the learning rate positive, got {epochs}, "
                         f"{batch_size}, {learning_rate}")
    generator = torch.Generator().manual_seed(seed)
    optimizer = torch.optim.Adam(model.parameters(), lr=learning_rate)
    model.train()
    history = []
    for _ in range(epochs):
        order = torch.randperm(observations.shape[0], generator=generator)
        total, count = 0.0, 0
        for start in range(0, len(order), batch_size):
            index = order[start : start + batch_size]
            logits, _ = model(observations[index])
            loss = F.cross_entropy(logits, actions[index])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += loss.item() * len(index)
            count += len(index)
        history.append(total / count)
    return history
