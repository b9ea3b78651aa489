"""The one rollout loop: a batch of games stepped T times by a ``Policy``, with a hook after every step.

Evaluation, PPO's rollouts, imitation datasets, the scripted pair's reports and ``batlab play`` all play through
``rollout``; each records what it needs in its ``hook``. Observations are encoded into one reused buffer, and only
when the policy reads them or the caller asks (``observe=True``): the scripted pair plays without them.
"""

from __future__ import annotations

from typing import Callable

import torch

from core.agents.policy import Policy, Sampler, refuse_sampling
from core.sim.dynamics import step as sim_step
from core.sim.encoding import NUM_CHANNELS, encode
from core.sim.layout import Layout
from core.sim.state import State

# hook(t, state, obs, actions, sparse, shaped) after step t: the state the actions were chosen in (not the next one),
# its (B, 2, 26, H, W) observations (None when nothing was encoded; the buffer is reused, so copy what you keep),
# the (B, 2) joint actions and the step's (B, 2) sparse and shaped rewards.
StepHook = Callable[[int, State, torch.Tensor | None, torch.Tensor, torch.Tensor, torch.Tensor], None]


def observation_buffer(layout: Layout, batch: int, device: torch.device | str) -> torch.Tensor:
    """An empty (batch, 2, 26, H, W) uint8 tensor for ``encode(..., out=)``."""
    return torch.empty(batch, 2, NUM_CHANNELS, layout.height, layout.width, dtype=torch.uint8, device=device)


def rollout(
    layout: Layout,
    policy: Policy,
    state: State,
    *,
    steps: int,
    horizon: int | None = None,
    sample: Sampler = refuse_sampling,
    hook: StepHook | None = None,
    observe: bool = False,
    obs: torch.Tensor | None = None,
    validate: bool = True,
) -> State:
    """Play ``steps`` steps of every game of ``state`` with ``policy``; returns the state after the last one.

    Args:
        horizon: the episode length the urgency channel counts down to (default ``steps``).
        sample: turns a logits policy's logits into actions (``core.agents.policy.ActionSampler``).
        observe: encode observations for ``hook`` even when the policy does not read them.
        obs: the buffer to encode into (default: a fresh ``observation_buffer``), e.g. one kept across rollouts.
        validate: check every joint action (hot loops whose policies are known to be valid turn it off).
    """
    horizon = steps if horizon is None else horizon
    buffer = None
    if policy.observes or observe:
        buffer = observation_buffer(layout, state.batch_size, state.device) if obs is None else obs
    for t in range(steps):
        if buffer is not None:
            encode(layout, state, horizon=horizon, out=buffer)
        actions = policy.act(state, buffer, sample)
        next_state, sparse, shaped = sim_step(layout, state, actions, validate=validate)
        if hook is not None:
            hook(t, state, buffer, actions, sparse, shaped)
        state = next_state
    return state


__all__ = ["StepHook", "observation_buffer", "rollout"]
