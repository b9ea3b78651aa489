"""Fictitious Co-Play (Strouse et al. 2021): a best response to a pool of self-play partners at several skill levels.

The pool holds, for each partner seed, three checkpoints: ``init`` (update 0), ``mid`` (the snapshot whose training
score is closest to half the final score) and ``final`` (the shipped agent). In every episode of every game the FCP
learner plays one chef, chosen at random, and a partner drawn uniformly from the pool plays the other (frozen, actions
sampled). Like SP agents, FCP agents are evaluated in self-play mode. The paper used 4 partners x 3 checkpoints.

``self_play_share`` (default 0: pure FCP, as Strouse et al. and the paper) is batlab's option for a variant: that
share of the games is played by the learner on both chefs instead. Measured on coordination_ring (checkpoints/README):
pure FCP learned to complement its partners (75-96 points per 400 steps with a trained SP partner) but never to play
the whole task itself (0 with a random partner and 0 in self-play, where it is evaluated).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import torch

from core.agents.checkpoint import CHECKPOINT_ROOT, load_agent
from core.agents.network import ActorCritic, NetworkConfig
from core.sim.layouts import load_layout
from core.training.ppo import PPOConfig, PPOTrainer
from core.training.selfplay import RUNS_ROOT, evaluate_and_save

PARTNER_LEVELS = ("init", "mid", "final")


def partner_ids(agent_id: str) -> list[str]:
    """The three pool members of a shipped SP agent: ``<id>-init``, ``<id>-mid`` and ``<id>`` itself."""
    return [f"{agent_id}-init", f"{agent_id}-mid", agent_id]


class PartnerPool:
    """Frozen partner policies; ``assign`` draws one per game, ``act`` samples their actions."""

    def __init__(self, models: list[ActorCritic], *, device: torch.device, generator: torch.Generator):
        if not models:
            raise ValueError("the partner pool is empty")
        self.models = [m.to(device).eval() for m in models]
        self.device, self.generator = device, generator
        self.partner_of_game = torch.zeros(0, dtype=torch.long, device=device)

    def assign(self, num_games: int) -> None:
        self.partner_of_game = torch.randint(len(self.models), (num_games,), generator=self.generator).to(self.device)

    @torch.inference_mode()
    def act(self, obs: torch.Tensor, game: torch.Tensor, chef: torch.Tensor) -> torch.Tensor:
        del chef  # partners act on their own perspective's observation, which obs already is
        actions = torch.empty(obs.shape[0], dtype=torch.long, device=self.device)
        who = self.partner_of_game[game]
        for index, model in enumerate(self.models):
            rows = (who == index).nonzero().squeeze(1)
            if rows.numel() == 0:
                continue
            logits, _ = model(obs.index_select(0, rows))
            probs = torch.softmax(logits.float(), -1).cpu()
            actions[rows] = torch.multinomial(probs, 1, generator=self.generator).squeeze(1).to(self.device)
        return actions


def learner_masks(num_games: int, rng: torch.Generator, self_play_share: float = 0.0) -> torch.Tensor:
    """(num_games, 2) learner slots for new episodes: one random side per game, both sides in a
    ``self_play_share`` of the games (drawn independently per game)."""
    side = torch.randint(2, (num_games,), generator=rng)
    mask = torch.zeros(num_games, 2, dtype=torch.bool)
    mask[torch.arange(num_games), side] = True
    if self_play_share > 0:
        mask[torch.rand(num_games, generator=rng) < self_play_share] = True
    return mask


def train_fcp(
    layout_name: str,
    partners: list[str],
    config: PPOConfig,
    *,
    run_dir: Path | None = None,
    resume: bool = False,
    out_dir: Path = CHECKPOINT_ROOT,
    checkpoint_root: Path = CHECKPOINT_ROOT,
    eval_games: int = 100,
    eval_steps: int = 800,
    progress: Callable[[dict[str, Any]], None] | None = None,
    self_play_share: float = 0.0,
) -> Path:
    """Train an FCP agent against ``partners`` (SP agent ids; each brings its init, mid and final checkpoints)."""
    if not 0.0 <= self_play_share < 1.0:
        raise ValueError(f"self_play_share must be in [0, 1), got {self_play_share}")
    layout = load_layout(layout_name)
    device = torch.device(config.device)
    members, models = [], []
    for agent_id in partners:
        for member in partner_ids(agent_id):
            model, meta = load_agent(member, root=checkpoint_root, device=device)
            if meta.get("layout", layout_name) != layout_name:
                raise ValueError(f"partner {member} was trained on {meta['layout']!r}, not {layout_name!r}")
            members.append(member)
            models.append(model)
    torch.manual_seed(config.seed)
    learner = ActorCritic(NetworkConfig(height=layout.height, width=layout.width))
    generator = torch.Generator().manual_seed(config.seed + 10_007)  # partners' own stream
    pool = PartnerPool(models, device=device, generator=generator)

    def episode_setup(num_games: int, rng: torch.Generator) -> torch.Tensor:
        pool.assign(num_games)
        return learner_masks(num_games, rng, self_play_share)

    run_dir = run_dir or RUNS_ROOT / layout_name / f"fcp-s{config.seed}"
    trainer = PPOTrainer(layout, learner, config, run_dir=run_dir, learner_mask_fn=episode_setup,
                         partner_act=pool.act, progress=progress)
    if resume:
        if trainer.load_state():
            pool.assign(config.num_envs)  # partner draws of the interrupted episodes are not restored
    elif (run_dir / "train_state.safetensors").exists():
        raise ValueError(f"{run_dir} already holds a training state: pass --resume to continue it or remove it")
    trainer.train()
    weights = out_dir / layout_name / f"fcp-s{config.seed}.safetensors"
    evaluate_and_save(trainer, weights, {"algorithm": "fcp", "partners": members, "self_play_share": self_play_share},
                      eval_games=eval_games, eval_steps=eval_steps)
    return weights
