"""``PPOConfig``: the settings of one PPO run, importable without torch (the command line builds its options from it).

The collapse guard's fields are described in ``core.training.ppo``'s module docstring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from core.errors import Refused


@dataclass
class PPOConfig:
    """Hyperparameters of one PPO run (each field's docstring is its --help)."""

    total_steps: int = 4_000_000
    """Environment steps to train for (one joint action in one game is one step)."""
    num_envs: int = 32
    """Games played in parallel."""
    horizon: int = 400
    """Episode length in steps (the training horizon of human_aware_rl)."""
    rollout_steps: int = 100
    """Steps of every game per update (must divide the horizon)."""
    epochs: int = 4
    """Passes over each rollout."""
    minibatches: int = 4
    """Minibatches per epoch."""
    learning_rate: float = 5e-4
    """Adam learning rate (annealed linearly to 0 when anneal_lr)."""
    anneal_lr: bool = True
    """Anneal the learning rate linearly to zero over the run."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_coef: float = 0.2
    """PPO ratio clipping epsilon."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    ent_coef_start: float = 0.01
    """Entropy bonus at the start of the run."""
    ent_coef_end: float = 0.01
    """Entropy bonus at the end (linear annealing)."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    shaping_horizon: int = 3_000_000
    """Steps over which the shaped-reward factor decays linearly from shaping_start to 0."""
    reward_scale: float = 1.0
    """Factor on every chef's training reward (sparse + shaped) before GAE; below 1 it keeps the value loss from
    dominating the shared trunk's gradient (scores are logged unscaled)."""
    shaping_start: float = 1.0
    """Shaped-reward factor at step 0 (1 as in human_aware_rl; 0 when fine-tuning an agent already trained)."""
    seed: int = 0
    """Seed of the network initialisation, action sampling and minibatch order."""
    device: str = "cpu"
    """torch device ("cuda" where one is available)."""
    bf16: bool = False
    """Run the network under bfloat16 autocast (CPU AMX / GPU tensor cores)."""
    sparse_conv1: bool = False
    """Compute the first convolution as a sparse product in the update too (CPU; same maths, 1.2-1.35x faster
    updates in float32 on a CPU without AVX-512: core.agents.network)."""
    checkpoint_every: int = 10
    """Save a resumable training state every N updates (and at the end)."""
    snapshot_every: int = 0
    """Also keep the policy weights every N updates, and at update 0, in run_dir/snapshots (0: never); FCP
    chooses its partners' init/mid/final checkpoints among them."""
    collapse_guard: bool = True
    """Roll back to the last healthy weights when the training score collapses (module docstring)."""
    collapse_min_score: float = 40.0
    """The guard arms once a batch of finished episodes averaged at least this team score (two soups)."""
    collapse_fraction: float = 0.2
    """A batch below this fraction of the best batch's mean score counts as collapsed."""
    collapse_patience: int = 3
    """Collapsed batches in a row that trigger a rollback."""
    collapse_max_rollbacks: int = 3
    """Rollbacks allowed in one run; one more collapse stops the run with TrainingCollapsed."""

    @property
    def steps_per_update(self) -> int:
        return self.num_envs * self.rollout_steps

    @property
    def num_updates(self) -> int:
        return max(1, math.ceil(self.total_steps / self.steps_per_update))

    def validate(self) -> None:
        for name in ("total_steps", "num_envs", "horizon", "epochs", "minibatches"):
            if getattr(self, name) < 1:
                raise Refused(f"{name} must be at least 1, got {getattr(self, name)}")
        if not 0 < self.gamma <= 1 or not 0 <= self.gae_lambda <= 1:
            raise Refused("gamma must be in (0, 1] and gae_lambda in [0, 1]")
        if not 0.0 <= self.shaping_start <= 1.0:
            raise Refused(f"shaping_start must be in [0, 1], got {self.shaping_start}")
        for name in ("learning_rate", "clip_coef", "reward_scale"):
            if getattr(self, name) <= 0:
                raise Refused(f"{name} must be positive, got {getattr(self, name)}")
        if self.rollout_steps < 1 or self.horizon % self.rollout_steps:
            raise Refused(f"rollout_steps must divide the horizon {self.horizon}, got {self.rollout_steps}")
        if (self.num_envs * self.rollout_steps * 2) % self.minibatches:
            raise Refused("num_envs * rollout_steps * 2 samples must split evenly into minibatches")
        if not 0.0 < self.collapse_fraction < 1.0:
            raise Refused(f"collapse_fraction must be in (0, 1), got {self.collapse_fraction}")
        if self.collapse_patience < 1 or self.collapse_max_rollbacks < 0:
            raise Refused("collapse_patience must be at least 1 and collapse_max_rollbacks at least 0")


FAST_UPDATES: dict[str, Any] = {"num_envs": 64, "epochs": 2, "minibatches": 8, "sparse_conv1": True}
"""The fast recipe's update shape: twice the games per update, half the gradient steps per sample, the sparse first
convolution in the update's forward pass. It is about throughput, not what is learnt, so BAT's fine-tune can take it
too (``BAT_RECIPES``)."""

RECIPES: dict[str, dict[str, Any]] = {
    "shipped": {},
    "fast": {
        "total_steps": 1_500_000, **FAST_UPDATES, "learning_rate": 1e-3, "shaping_horizon": 1_000_000,
        "reward_scale": 0.1,
    },
}
"""Named self-play recipes, as PPOConfig settings over its defaults. "shipped" made the shipped agents (the defaults);
"fast" reaches the paper's Extra-SP score on coordination_ring in the fewest environment steps we found
(docs/results/time-to-agent.md)."""


def recipe_config(name: str, **settings: Any) -> PPOConfig:
    """The PPOConfig of recipe ``name`` with ``settings`` over it (they win over the recipe's); ``Refused`` for an
    unknown name or setting."""
    if name not in RECIPES:
        raise Refused(f"unknown recipe {name!r}; known: {', '.join(RECIPES)}")
    unknown = sorted(set(settings) - set(PPOConfig.__dataclass_fields__))
    if unknown:
        raise Refused(f"unknown PPO settings {unknown}")
    config = PPOConfig(**{**RECIPES[name], **settings})
    config.validate()
    return config
