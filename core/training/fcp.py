"""Fictitious Co-Play (Strouse et al. 2021): a best response to a pool of self-play partners at several skill levels.

The pool holds, for each partner seed, three checkpoints: ``init`` (update 0), ``mid`` (the snapshot whose training
score is closest to half the final score) and ``final`` (the shipped agent). In every episode of every game the FCP
learner plays one chef, chosen at random, and a partner drawn uniformly from the pool plays the other (frozen, actions
sampled). Like SP agents, FCP agents are evaluated in self-play mode. The paper used 4 partners x 3 checkpoints.

``self_play_share`` (default 0: pure FCP, as Strouse et al. and the paper) is batlab's option for a variant: that
share of the games is played by the learner on both chefs instead. Measured on coordination_ring (checkpoints/README):
pure FCP learned to complement its partners (75-96 points per 400 steps with a trained SP partner) but never to play
the whole task itself (0 with a random partner and 0 in self-play, where it is evaluated). A share of 0.25 fixed that
there (214 in self-play) but not on cross (0 after 6M steps, 73-270 in cross-play with trained partners) nor
double_rings (0 after 3M), and a constant 0.5 did not either (double_rings 0 after 1.9M); the later layouts start with
every game in self-play and fall linearly to half of them (``self_play_share_start``, ``self_play_share_horizon``),
learning the task as SP agents do before partnering the pool. ``cross_play_scores`` measures the trained agent with each
final partner (``core.eval``'s cross-play), recorded in its sidecar beside the self-play score.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import torch
from torch.nn import functional as F

from core.agents.checkpoint import CHECKPOINT_ROOT
from core.agents.network import LEAKY_RELU_SLOPE, ActorCritic, NetworkConfig
from core.agents.registry import load_agent
from core.errors import Refused
from core.eval import evaluate
from core.sim.layout import Layout
from core.sim.layouts import load_layout
from core.training.ppo import PPOConfig, PPOTrainer, linear, with_snapshots
from core.training.selfplay import RUNS_ROOT, evaluate_and_save

PARTNER_LEVELS = ("init", "mid", "final")


def partner_ids(agent_id: str) -> list[str]:
    """The three pool members of a shipped SP agent: ``<id>-init``, ``<id>-mid`` and ``<id>`` itself."""
    return [f"{agent_id}-init", f"{agent_id}-mid", agent_id]


class PartnerPool:
    """Frozen partner policies; ``assign`` draws one per game, ``act`` samples their actions.

    All partners run in one forward pass: their weights stacked, the convolutions as one grouped convolution and
    the dense layers as batched matrix products, each partner's rows padded to the largest partner's count. On
    coordination_ring with 9 partners and 24 rows a step, ``act`` takes 1.5 ms instead of 3.8 ms with nine separate
    forwards (1 torch thread, 2026-12-13); logits equal to the separate forwards' to float rounding (tested).
    Actions are then sampled partner by partner, in pool order, as before.
    """

    def __init__(self, models: list[ActorCritic], *, device: torch.device, generator: torch.Generator):
        if not models:
            raise Refused("the partner pool is empty")
        if len({m.config for m in models}) != 1:
            raise Refused("the partners of one pool must share a network configuration (one layout)")
        self.models = [m.to(device).eval() for m in models]
        self.device, self.generator = device, generator
        self.partner_of_game = torch.zeros(0, dtype=torch.long, device=device)
        with torch.no_grad():
            self._convs = [
                (torch.cat([getattr(m, name).weight for m in self.models]).contiguous(memory_format=torch.channels_last),
                 torch.cat([getattr(m, name).bias for m in self.models]), getattr(self.models[0], name).padding)
                for name in ("conv1", "conv2", "conv3")
            ]
            layers = [*range(len(self.models[0].dense)), "head"]
            self._dense = [
                (torch.stack([(m.logits_head if i == "head" else m.dense[i]).weight for m in self.models]),
                 torch.stack([(m.logits_head if i == "head" else m.dense[i]).bias for m in self.models]))
                for i in layers
            ]

    def logits(self, obs: torch.Tensor, who: torch.Tensor) -> torch.Tensor:
        """Logits of row i under partner ``who[i]``, all partners in one pass (see the class docstring)."""
        count = len(self.models)
        counts = torch.bincount(who, minlength=count)
        order = torch.argsort(who, stable=True)
        slot = torch.empty_like(who)
        slot[order] = torch.arange(len(who), device=who.device) - (torch.cumsum(counts, 0) - counts)[who[order]]
        x = torch.zeros(int(counts.max()), count, *obs.shape[1:], device=obs.device)
        x[slot, who] = obs.float()
        x = x.flatten(1, 2).contiguous(memory_format=torch.channels_last)
        for weight, bias, padding in self._convs:
            x = F.leaky_relu(F.conv2d(x, weight, bias, padding=padding, groups=count), LEAKY_RELU_SLOPE)
        x = x.reshape(x.shape[0], count, -1)  # per partner, the (channel, row, column) order of flatten(1)
        for index, (weight, bias) in enumerate(self._dense):
            x = torch.einsum("npi,poi->npo", x, weight) + bias
            if index < len(self._dense) - 1:
                x = F.leaky_relu(x, LEAKY_RELU_SLOPE)
        return x[slot, who]

    def assign(self, num_games: int) -> None:
        self.partner_of_game = torch.randint(len(self.models), (num_games,), generator=self.generator).to(self.device)

    @torch.inference_mode()
    def act(self, obs: torch.Tensor, game: torch.Tensor, chef: torch.Tensor) -> torch.Tensor:
        del chef  # partners act on their own perspective's observation, which obs already is
        actions = torch.empty(obs.shape[0], dtype=torch.long, device=self.device)
        who = self.partner_of_game[game]
        if who.numel() == 0:
            return actions
        probs_all = torch.softmax(self.logits(obs, who), -1).cpu()
        for index in range(len(self.models)):
            rows = (who == index).nonzero().squeeze(1)
            if rows.numel() == 0:
                continue
            probs = probs_all.index_select(0, rows.cpu())
            actions[rows] = torch.multinomial(probs, 1, generator=self.generator).squeeze(1).to(self.device)
        return actions


def self_play_share_at(step: int, *, start: float, end: float, horizon: int) -> float:
    """The self-play share of the episodes that begin at env step ``step``: linear from ``start`` to ``end`` over the
    first ``horizon`` steps, then ``end`` (``end`` throughout when ``horizon`` is 0)."""
    return linear(start, end, step / horizon) if horizon > 0 else end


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
    self_play_share_start: float | None = None,
    self_play_share_horizon: int | None = None,
) -> Path:
    """Train an FCP agent against ``partners`` (SP agent ids; each brings its init, mid and final checkpoints).

    The self-play share falls linearly from ``self_play_share_start`` (default: ``self_play_share``, a constant share)
    to ``self_play_share`` over the first ``self_play_share_horizon`` env steps (default: the shaping horizon).
    """
    if not 0.0 <= self_play_share < 1.0:
        raise Refused(f"self_play_share must be in [0, 1), got {self_play_share}")
    share_start = self_play_share if self_play_share_start is None else self_play_share_start
    if not 0.0 <= share_start <= 1.0:
        raise Refused(f"self_play_share_start must be in [0, 1], got {share_start}")
    share_horizon = config.shaping_horizon if self_play_share_horizon is None else self_play_share_horizon
    if share_horizon < 0:
        raise Refused(f"self_play_share_horizon must be at least 0, got {share_horizon}")
    layout = load_layout(layout_name)
    config = with_snapshots(config)
    device = torch.device(config.device)
    members, models = [], []
    for agent_id in partners:
        for member in partner_ids(agent_id):
            model, meta = load_agent(member, root=checkpoint_root, device=device)
            if meta.get("layout", layout_name) != layout_name:
                raise Refused(f"partner {member} was trained on {meta['layout']!r}, not {layout_name!r}")
            members.append(member)
            models.append(model)
    torch.manual_seed(config.seed)
    learner = ActorCritic(NetworkConfig(height=layout.height, width=layout.width))
    generator = torch.Generator().manual_seed(config.seed + 10_007)  # partners' own stream
    pool = PartnerPool(models, device=device, generator=generator)

    def episode_setup(num_games: int, rng: torch.Generator) -> torch.Tensor:
        pool.assign(num_games)
        share = self_play_share_at(trainer.global_step, start=share_start, end=self_play_share, horizon=share_horizon)
        return learner_masks(num_games, rng, share)

    run_dir = run_dir or RUNS_ROOT / layout_name / f"fcp-s{config.seed}"
    trainer = PPOTrainer(layout, learner, config, run_dir=run_dir, learner_mask_fn=episode_setup,
                         partner_act=pool.act, progress=progress)
    if resume:
        if trainer.load_state():
            pool.assign(config.num_envs)  # partner draws of the interrupted episodes are not restored
    elif (run_dir / "train_state.safetensors").exists():
        raise Refused(f"{run_dir} already holds a training state: pass --resume to continue it or remove it")
    trainer.train()
    weights = out_dir / layout_name / f"fcp-s{config.seed}.safetensors"
    finals = {agent_id: models[members.index(agent_id)] for agent_id in partners}
    cross_play = cross_play_scores(trainer.model, layout, finals, games=eval_games, steps=eval_steps, seed=config.seed,
                                   device=config.device)
    schedule = {"self_play_share_start": share_start, "self_play_share_horizon": share_horizon}
    evaluate_and_save(trainer, weights, {"algorithm": "fcp", "partners": members, "self_play_share": self_play_share,
                                         **(schedule if share_start != self_play_share else {}),
                                         "cross_play": cross_play}, eval_games=eval_games, eval_steps=eval_steps)
    return weights


def cross_play_scores(model: ActorCritic, layout: Layout, partners: dict[str, ActorCritic], *, games: int, steps: int,
                      seed: int, device: str = "cpu") -> dict[str, dict[str, Any]]:
    """The evaluation protocol in cross-play with each partner (``core.eval``: the agent on either chef in half the
    games): how well the agent coordinates with them, recorded beside the self-play score an FCP agent ships with."""
    scores = {}
    for agent_id, partner in partners.items():
        result = evaluate(model, layout, games=games, steps=steps, seed=seed, device=device, partner=partner)
        scores[agent_id] = {"mean": result.mean, "se": result.se,
                            "protocol": f"{games} games x {steps} steps, cross-play, sampled actions, seed {seed}"}
    return scores
