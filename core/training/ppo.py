"""PPO, written once and shared by every trainer (self-play, FCP, the BAT fine-tune and its baselines).

Batched rollouts on the torch simulator, generalised advantage estimation, the clipped PPO objective with a value
loss and an entropy bonus annealed linearly, gradient clipping, and reward = sparse + factor x shaped with the factor
annealed linearly from 1 to 0 over ``shaping_horizon`` steps (as in human_aware_rl). Each chef is a PPO sample: a
chef's reward is the team's sparse reward plus its own shaped reward. Episodes end at the training horizon (400),
where nothing is bootstrapped; a rollout is ``rollout_steps`` steps of every game (a divisor of the horizon), cut
episodes are bootstrapped with the value of the state after the cut, and the games carry over to the next rollout.
The resumable training state holds the games too, so a resumed run continues exactly where it stopped.

The collapse guard (batlab's, beyond the paper; ``collapse_guard``): two of our first nine self-play runs fell, within a
few updates, from a healthy training score to 0 for good (entropy dropped to 0.1 in one update and the value loss to
nearly 0: the policy stopped cooking). The guard watches the mean team score of each batch of finished episodes; once
the best batch reached ``collapse_min_score``, ``collapse_patience`` batches in a row below ``collapse_fraction`` x
best roll the model and optimizer back to the last weights whose next batch was healthy (the schedules and the random
generators run on), and a run that collapses more than ``collapse_max_rollbacks`` times stops with an error instead of
shipping a broken agent. It only copies tensors and draws nothing from the generators, so a run that never triggers
it is bit-identical to one without it; for the same reason a resumed run may switch it off while it has rolled
nothing back (RADIAL-PPO runs without it: ``core.defense.jobs``).
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from core.agents.network import ActorCritic, train_forward
from core.agents.policy import Sampler
from core.agents.rollout import observation_buffer, rollout
from core.errors import Refused
from core.sim.encoding import NUM_CHANNELS, encode
from core.sim.layout import Layout
from core.sim.state import State, initial_state
from core.training.config import PPOConfig


class TrainingCollapsed(RuntimeError):
    """The training score collapsed again after the collapse guard's last allowed rollback."""


def compute_gae(
    rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, last_value: torch.Tensor, *, gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimates over a (T, N) rollout.

    ``dones[t]`` is 1 when the episode ended with step ``t`` (nothing after it is bootstrapped); ``last_value`` is
    V(s_T) for the state after the rollout. Returns (advantages, returns = advantages + values).
    """
    steps = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    running = torch.zeros_like(last_value)
    for t in reversed(range(steps)):
        next_value = last_value if t == steps - 1 else values[t + 1]
        not_done = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_value * not_done - values[t]
        running = delta + gamma * gae_lambda * not_done * running
        advantages[t] = running
    return advantages, advantages + values


def clipped_surrogate(ratio: torch.Tensor, advantages: torch.Tensor, clip_coef: float) -> torch.Tensor:
    """PPO's clipped policy objective, negated to minimise: mean of max(-A r, -A clip(r, 1 - c, 1 + c))."""
    return torch.max(-advantages * ratio, -advantages * ratio.clamp(1 - clip_coef, 1 + clip_coef)).mean()


def ppo_loss(
    logits: torch.Tensor, values: torch.Tensor, actions: torch.Tensor, old_logprobs: torch.Tensor,
    advantages: torch.Tensor, returns: torch.Tensor, *, clip_coef: float, vf_coef: float, ent_coef: float,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The clipped PPO objective (to minimise) on one minibatch, with its parts for logging."""
    log_probs = F.log_softmax(logits.float(), dim=-1)
    new_logprobs = log_probs.gather(1, actions.unsqueeze(1)).squeeze(1)
    entropy = -(log_probs.exp() * log_probs).sum(-1).mean()
    ratio = (new_logprobs - old_logprobs).exp()
    policy_loss = clipped_surrogate(ratio, advantages, clip_coef)
    value_loss = 0.5 * (values.float() - returns).pow(2).mean()
    loss = policy_loss + vf_coef * value_loss - ent_coef * entropy
    with torch.no_grad():
        approx_kl = ((ratio - 1) - (new_logprobs - old_logprobs)).mean()
        clip_fraction = ((ratio - 1).abs() > clip_coef).float().mean()
    stats = {
        "losses/policy": policy_loss.item(), "losses/value": value_loss.item(), "losses/entropy": entropy.item(),
        "losses/approx_kl": approx_kl.item(), "losses/clip_fraction": clip_fraction.item(),
    }
    return loss, stats


SNAPSHOTS_PER_RUN = 20


def with_snapshots(config: PPOConfig) -> PPOConfig:
    """``config`` keeping about ``SNAPSHOTS_PER_RUN`` policy snapshots when it keeps none. An SP run's snapshots are
    the pool FCP picks its partners' init and mid among; in any run they keep the policies from before a collapse
    the guard could not undo (a stopped run is otherwise left with only its collapsed training state)."""
    if config.snapshot_every:
        return config
    return replace(config, snapshot_every=max(1, config.num_updates // SNAPSHOTS_PER_RUN))


@contextlib.contextmanager
def flush_subnormals(enabled: bool = True) -> Iterator[None]:
    """Flush subnormal floats (below 1.2e-38) to zero inside the block, on this thread, and turn that off after it.

    They take a slow path on x86 CPUs, and RADIAL-PPO's interval-bound loss drives activations and gradients into
    them: an update on coordination_ring took 29.3 s instead of 3.2 s (1 thread, epsilon 1/255). The flag is the
    thread's, not the tensors', so it is set only around the update (other code in the process, e.g. the dashboard's
    or hypothesis's float handling, keeps IEEE behaviour); it is left off afterwards, the process default.
    """
    if not enabled:
        yield
        return
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


def linear(start: float, end: float, fraction: float) -> float:
    return start + (end - start) * min(max(fraction, 0.0), 1.0)


StartStateFn = Callable[[int, torch.Generator], State]
# loss_hook(model, minibatch, ppo_loss, stats) -> the loss to minimise. The minibatch dict holds obs, actions,
# old_logprobs, advantages (normalised), returns, the model's logits and values on obs (with their graph) and the
# run's progress fraction; stats may be extended for logging.
# RADIAL-PPO mixes its adversarial loss in through it.
LossHook = Callable[[ActorCritic, dict[str, Any], torch.Tensor, dict[str, float]], torch.Tensor]
# A copy of the model's and the optimizer's tensors: {"model": {name: tensor}, "optim": {param index: {name: tensor}}}.
Snapshot = dict[str, dict]


def _clone(snapshot: Snapshot) -> Snapshot:
    return {
        "model": {k: v.detach().clone() for k, v in snapshot["model"].items()},
        "optim": {i: {k: torch.as_tensor(v).detach().clone() for k, v in s.items()} for i, s in snapshot["optim"].items()},
    }


def _copy_snapshot(model: nn.Module, optimizer: torch.optim.Optimizer) -> Snapshot:
    return _clone({"model": model.state_dict(), "optim": optimizer.state_dict()["state"]})


def _pack(prefix: str, snapshot: Snapshot) -> dict[str, torch.Tensor]:
    """Flatten a snapshot into safetensors entries ``<prefix>model.<name>`` and ``<prefix>optim.<index>.<name>``."""
    tensors = {f"{prefix}model.{k}": v.detach().cpu().contiguous() for k, v in snapshot["model"].items()}
    for index, param_state in snapshot["optim"].items():
        for key, value in param_state.items():
            tensors[f"{prefix}optim.{index}.{key}"] = torch.as_tensor(value).detach().cpu().contiguous()
    return tensors


def _unpack(prefix: str, tensors: dict[str, torch.Tensor], device: torch.device) -> Snapshot | None:
    """The inverse of ``_pack`` (None when the file holds no ``<prefix>model.*`` entries)."""
    model_key, optim_key = prefix + "model.", prefix + "optim."
    model = {k.removeprefix(model_key): v for k, v in tensors.items() if k.startswith(model_key)}
    if not model:
        return None
    optim: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        if key.startswith(optim_key):
            index, name = key.removeprefix(optim_key).split(".", 1)
            optim.setdefault(int(index), {})[name] = value.to(device)
    return {"model": model, "optim": optim}


@dataclass
class Rollout:
    """One update's worth of experience for the learner's chef slots, flattened to (T, N) per chef sample."""

    obs: torch.Tensor  # (T, N, 26, H, W) uint8
    actions: torch.Tensor  # (T, N)
    logprobs: torch.Tensor
    values: torch.Tensor
    rewards: torch.Tensor
    dones: torch.Tensor
    last_value: torch.Tensor  # (N,) V of the state after the rollout (ignored where the episode ended)
    episode_scores: list[float] = field(default_factory=list)


PartnerAct = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


class _Learner:
    """The policy of one PPO rollout: the learner samples its chef slots from the model on the training device and
    keeps what the update needs (observations, action, probabilities, value); ``partner_act`` plays the other slots."""

    observes = True

    def __init__(self, forward: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]],
                 sampler: torch.Generator, mask: torch.Tensor, partner_act: PartnerAct | None) -> None:
        self.forward, self.sampler, self.partner_act = forward, sampler, partner_act
        self.learner_slots = mask.view(-1).nonzero().squeeze(1)  # indices into the (n * 2) chef slots
        self.partner_slots = (~mask).view(-1).nonzero().squeeze(1)

    def check(self, layout: Layout) -> None:
        """The trainer built the model for its layout."""

    def to(self, device: torch.device | str) -> _Learner:
        return self

    def reset(self) -> None:
        """Games carry over between rollouts: nothing to forget."""

    def act(self, state: State, obs: torch.Tensor | None, sample: Sampler) -> torch.Tensor:
        assert obs is not None
        n = obs.shape[0]
        flat_obs = obs.view(n * 2, *obs.shape[2:])
        self.obs = flat_obs.index_select(0, self.learner_slots)
        logits, self.value = self.forward(self.obs)
        self.probs = torch.softmax(logits, dim=-1)
        self.action = torch.multinomial(self.probs, 1, generator=self.sampler).squeeze(1)
        joint = torch.empty(n * 2, dtype=torch.long, device=obs.device)
        joint[self.learner_slots] = self.action
        if self.partner_slots.numel():
            assert self.partner_act is not None
            joint[self.partner_slots] = self.partner_act(
                flat_obs.index_select(0, self.partner_slots), self.partner_slots // 2, self.partner_slots % 2
            )
        return joint.view(n, 2)


class PPOTrainer:
    """Trains ``model`` with PPO on ``layout``; subclasses or hooks decide who controls which chef.

    ``learner_mask`` (num_envs, 2) says which chef slots the learner plays (self-play: all); the others are played by
    ``partner_act(obs (M, 26, H, W), env_index (M,), chef (M,)) -> actions (M,)``. ``start_state_fn(num_envs, rng)``
    gives each episode's start states (default: the standard start state).
    """

    def __init__(
        self,
        layout: Layout,
        model: ActorCritic,
        config: PPOConfig,
        *,
        run_dir: Path | None = None,
        start_state_fn: StartStateFn | None = None,
        learner_mask_fn: Callable[[int, torch.Generator], torch.Tensor] | None = None,
        partner_act: PartnerAct | None = None,
        loss_hook: LossHook | None = None,
        progress: Callable[[dict[str, Any]], None] | None = None,
    ):
        config.validate()
        self.layout, self.config = layout, config
        self.device = torch.device(config.device)
        self.model = model.to(self.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.learning_rate, eps=1e-5)
        self.generator = torch.Generator(device="cpu").manual_seed(config.seed)
        # Actions are sampled on the training device, from a seeded generator of that device.
        self.sampler = (
            self.generator if self.device.type == "cpu"
            else torch.Generator(device=self.device).manual_seed(config.seed + 1)
        )
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.start_state_fn = start_state_fn or (lambda n, rng: initial_state(layout, n, device=self.device))
        self.learner_mask_fn = learner_mask_fn
        self.partner_act = partner_act
        self.loss_hook = loss_hook
        self.progress = progress
        self.update = 0
        self.global_step = 0
        self.wall_clock_s = 0.0
        self.history: list[dict[str, Any]] = []
        self.games: State | None = None  # the games in progress (None: start new episodes)
        self.learner_mask: torch.Tensor | None = None
        self.team_score: torch.Tensor | None = None
        self.last_scores = (float("nan"), float("nan"))  # mean and max team score of the last finished episodes
        # The collapse guard's state: best batch score, collapsed batches in a row, rollbacks so far, and the
        # update of the weights it would roll back to; "good" is those weights, "candidate" the weights that the
        # next healthy batch of episodes validates.
        self.guard: dict[str, float | int] = {
            "best": 0.0, "low": 0, "rollbacks": 0, "good_update": -1, "candidate_update": -1,
        }
        self.guard_good: Snapshot | None = None
        self.guard_candidate: Snapshot | None = None

    # ------------------------------------------------------------------ rollout

    def _policy(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.config.bf16):
            logits, values = self.model(obs)
        return logits.float(), values.float()

    def shaping_factor(self) -> float:
        return linear(self.config.shaping_start, 0.0, self.global_step / max(self.config.shaping_horizon, 1))

    def _new_episodes(self) -> None:
        n = self.config.num_envs
        self.games = self.start_state_fn(n, self.generator)
        self.learner_mask = (
            self.learner_mask_fn(n, self.generator).to(self.device)
            if self.learner_mask_fn
            else torch.ones(n, 2, dtype=torch.bool, device=self.device)
        )
        self.team_score = torch.zeros(n, device=self.device)

    @torch.inference_mode()
    def collect(self) -> Rollout:
        """Play ``rollout_steps`` steps of every game through the shared rollout loop and keep the learner's samples."""
        cfg, layout = self.config, self.layout
        n, t_max = cfg.num_envs, cfg.rollout_steps
        if self.games is None or int(self.games.timestep[0]) >= cfg.horizon:
            self._new_episodes()
        state, mask = self.games, self.learner_mask
        learner = _Learner(self._policy, self.sampler, mask, self.partner_act)
        samples = learner.learner_slots.numel()
        h, w = layout.height, layout.width
        obs_now = observation_buffer(layout, n, self.device)
        stored_obs = torch.empty(t_max, samples, NUM_CHANNELS, h, w, dtype=torch.uint8, device=self.device)
        actions = torch.empty(t_max, samples, dtype=torch.long, device=self.device)
        logprobs = torch.empty(t_max, samples, device=self.device)
        values = torch.empty(t_max, samples, device=self.device)
        rewards = torch.empty(t_max, samples, device=self.device)
        dones = torch.zeros(t_max, samples, device=self.device)
        finished: list[float] = []
        factor = self.shaping_factor()
        ends_at = cfg.horizon - int(state.timestep[0]) - 1  # the step that ends every game (they end together)

        def record(t: int, _state: State, _obs: torch.Tensor | None, _joint: torch.Tensor, sparse: torch.Tensor,
                   shaped: torch.Tensor) -> None:
            team = sparse.sum(1, keepdim=True).float()
            chef_reward = (team + factor * shaped.float()).view(-1).index_select(0, learner.learner_slots)
            chef_reward = chef_reward * cfg.reward_scale  # exact for the default 1
            stored_obs[t] = learner.obs
            actions[t], values[t], rewards[t] = learner.action, learner.value, chef_reward
            logprobs[t] = torch.log(learner.probs.gather(1, learner.action.unsqueeze(1)).squeeze(1) + 1e-12)
            self.team_score += team.squeeze(1)
            if t >= ends_at:
                dones[t] = 1.0
                finished.extend(self.team_score.tolist())

        state = rollout(layout, learner, state, steps=t_max, horizon=cfg.horizon, hook=record, obs=obs_now,
                        validate=False)
        self.games = state
        self.global_step += n * t_max
        if int(state.timestep[0]) >= cfg.horizon:
            last_value = torch.zeros(samples, device=self.device)
        else:
            encode(layout, state, horizon=cfg.horizon, out=obs_now)
            _, last_value = self._policy(obs_now.view(n * 2, NUM_CHANNELS, h, w).index_select(0, learner.learner_slots))
        return Rollout(stored_obs, actions, logprobs, values, rewards, dones, last_value, finished)

    # ------------------------------------------------------------------ update

    def learn(self, rollout: Rollout) -> dict[str, float]:
        """One PPO update (``epochs`` x ``minibatches``) on ``rollout``, with subnormal floats flushed on CPU."""
        with flush_subnormals(self.device.type == "cpu"):
            return self._learn(rollout)

    def _learn(self, rollout: Rollout) -> dict[str, float]:
        cfg = self.config
        fraction = self.update / cfg.num_updates
        if cfg.anneal_lr:
            for group in self.optimizer.param_groups:
                group["lr"] = cfg.learning_rate * (1.0 - fraction)
        ent_coef = linear(cfg.ent_coef_start, cfg.ent_coef_end, fraction)
        advantages, returns = compute_gae(
            rollout.rewards, rollout.values, rollout.dones, rollout.last_value,
            gamma=cfg.gamma, gae_lambda=cfg.gae_lambda,
        )
        obs = rollout.obs.flatten(0, 1)
        actions, old_logprobs = rollout.actions.flatten(), rollout.logprobs.flatten()
        advantages, returns = advantages.flatten(), returns.flatten()
        total = obs.shape[0]
        minibatch = max(1, total // cfg.minibatches)
        sums: dict[str, float] = {}
        count = 0
        for _ in range(cfg.epochs):
            order = torch.randperm(total, generator=self.generator).to(self.device)
            for start in range(0, total - minibatch + 1, minibatch):
                idx = order[start : start + minibatch]
                mb_adv = advantages[idx]
                mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=cfg.bf16):
                    logits, values = train_forward(self.model, obs[idx], sparse=cfg.sparse_conv1)
                loss, stats = ppo_loss(
                    logits, values, actions[idx], old_logprobs[idx], mb_adv, returns[idx],
                    clip_coef=cfg.clip_coef, vf_coef=cfg.vf_coef, ent_coef=ent_coef,
                )
                if self.loss_hook is not None:
                    batch = {"obs": obs[idx], "actions": actions[idx], "old_logprobs": old_logprobs[idx],
                             "advantages": mb_adv, "returns": returns[idx], "logits": logits, "values": values,
                             "fraction": fraction}
                    loss = self.loss_hook(self.model, batch, loss, stats)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(self.model.parameters(), cfg.max_grad_norm)
                self.optimizer.step()
                for key, value in stats.items():
                    sums[key] = sums.get(key, 0.0) + value
                count += 1
        self.update += 1
        out = {key: value / count for key, value in sums.items()}
        out["charts/entropy_coef"] = ent_coef
        out["charts/learning_rate"] = self.optimizer.param_groups[0]["lr"]
        return out

    # ------------------------------------------------------------------ loop, checkpoints, resume

    def train(self, *, should_stop: Callable[[], bool] | None = None) -> list[dict[str, Any]]:
        """Run until ``total_steps`` (or ``should_stop()``), logging one JSONL record per update."""
        cfg = self.config
        log_file = None
        if self.run_dir is not None:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            log_file = open(self.run_dir / "metrics.jsonl", "a")
        if self.run_dir is not None and cfg.snapshot_every and self.update == 0:
            self.save_snapshot()
        try:
            while self.update < cfg.num_updates:
                if should_stop is not None and should_stop():
                    break
                start = time.perf_counter()
                factor = self.shaping_factor()
                rollout = self.collect()
                stats = self.learn(rollout)
                elapsed = time.perf_counter() - start
                self.wall_clock_s += elapsed
                rolled_back = None
                if rollout.episode_scores:
                    scores = torch.tensor(rollout.episode_scores)
                    self.last_scores = (float(scores.mean()), float(scores.max()))
                    if cfg.collapse_guard:
                        rolled_back = self._watch_for_collapse(self.last_scores[0])
                record = {
                    "update": self.update,
                    "global_step": self.global_step,
                    "charts/episode_score": self.last_scores[0],
                    "charts/episode_score_max": self.last_scores[1],
                    "charts/shaping_factor": factor,
                    "perf/steps_per_s": cfg.steps_per_update / elapsed,
                    "perf/wall_clock_s": self.wall_clock_s,
                    "total_steps": cfg.num_updates * cfg.steps_per_update,
                    **stats,
                }
                if cfg.collapse_guard:
                    record["guard/rollbacks"] = self.guard["rollbacks"]
                if rolled_back is not None:
                    record["guard/rolled_back_to_update"] = rolled_back
                self.history.append(record)
                if log_file is not None:
                    log_file.write(json.dumps(record) + "\n")
                    log_file.flush()
                if self.progress is not None:
                    self.progress(record)
                if self.run_dir is not None and cfg.snapshot_every and self.update % cfg.snapshot_every == 0:
                    self.save_snapshot()
                if self.run_dir is not None and (self.update % cfg.checkpoint_every == 0 or self.update == cfg.num_updates):
                    self.save_state()
        finally:
            if log_file is not None:
                log_file.close()
        return self.history

    def _watch_for_collapse(self, batch_score: float) -> int | None:
        """The collapse guard, after each batch of finished episodes; the update rolled back to, or None."""
        cfg, guard = self.config, self.guard
        guard["best"] = max(guard["best"], batch_score)
        if guard["best"] >= cfg.collapse_min_score and batch_score < cfg.collapse_fraction * guard["best"]:
            guard["low"] += 1
            self.guard_candidate = None  # the weights that played this batch are no longer trusted
            if guard["low"] < cfg.collapse_patience or self.guard_good is None:
                return None
            if guard["rollbacks"] >= cfg.collapse_max_rollbacks:
                raise TrainingCollapsed(
                    f"the training score collapsed (batch mean {batch_score:.1f}, best {guard['best']:.1f}) after "
                    f"{guard['rollbacks']} rollbacks at update {self.update}; the run is kept in {self.run_dir}"
                )
            restored = _clone(self.guard_good)  # the optimizer steps its state in place: keep the snapshot intact
            self.model.load_state_dict(restored["model"])
            self.optimizer.load_state_dict(
                {"state": restored["optim"], "param_groups": self.optimizer.state_dict()["param_groups"]}
            )
            guard["rollbacks"] += 1
            guard["low"] = 0
            self.games = None  # start fresh episodes with the restored weights
            return int(guard["good_update"])
        guard["low"] = 0
        if self.guard_candidate is not None:
            self.guard_good, guard["good_update"] = self.guard_candidate, guard["candidate_update"]
        self.guard_candidate = _copy_snapshot(self.model, self.optimizer)
        guard["candidate_update"] = self.update
        return None

    def save_snapshot(self) -> Path:
        """Keep the current policy as run_dir/snapshots/update-NNNNNN.safetensors, with the training score then."""
        from core.agents.checkpoint import save_checkpoint

        assert self.run_dir is not None
        path = self.run_dir / "snapshots" / f"update-{self.update:06d}.safetensors"
        save_checkpoint(path, self.model, {
            "update": self.update, "steps": self.global_step,
            "training_score": None if math.isnan(self.last_scores[0]) else self.last_scores[0],
        })
        return path

    def save_state(self) -> Path:
        """Write the resumable training state (model, optimizer, RNG, counters) into ``run_dir``."""
        from safetensors.torch import save_file

        assert self.run_dir is not None
        optim = self.optimizer.state_dict()
        tensors = _pack("", {"model": self.model.state_dict(), "optim": optim["state"]})
        for prefix, snapshot in (("guard.good.", self.guard_good), ("guard.candidate.", self.guard_candidate)):
            if snapshot is not None:
                tensors.update(_pack(prefix, snapshot))
        tensors["rng"] = self.generator.get_state()
        if self.sampler is not self.generator:
            tensors["rng_device"] = self.sampler.get_state()
        if self.games is not None:
            for name in ("pos", "ori", "held", "objects", "pot_onions", "pot_tick", "timestep"):
                tensors[f"games.{name}"] = getattr(self.games, name).detach().cpu().contiguous()
            tensors["games.learner_mask"] = self.learner_mask.cpu().contiguous()
            tensors["games.team_score"] = self.team_score.cpu().contiguous()
        path = self.run_dir / "train_state.safetensors"
        tmp = path.with_suffix(".tmp")
        save_file(tensors, str(tmp))
        meta = {
            "update": self.update, "global_step": self.global_step, "wall_clock_s": self.wall_clock_s,
            "last_scores": list(self.last_scores), "guard": self.guard,
            "param_groups": optim["param_groups"], "config": asdict(self.config),
        }
        (self.run_dir / "train_state.json").write_text(json.dumps(meta, indent=2))
        tmp.replace(path)
        return path

    def _truncate_log(self) -> None:
        """Drop the metrics records written after the saved state (an interrupted run logs up to checkpoint_every - 1
        updates past its last state), so the resumed log holds each update once."""
        log = self.run_dir / "metrics.jsonl"
        if not log.is_file():
            return
        lines = log.read_text().splitlines(keepends=True)
        kept = [line for line in lines if line.strip() and json.loads(line)["update"] <= self.update]
        if len(kept) != len(lines):
            tmp = log.with_suffix(".tmp")
            tmp.write_text("".join(kept))
            tmp.replace(log)

    def load_state(self) -> bool:
        """Resume from ``run_dir`` if it holds a training state; True when something was loaded."""
        from safetensors.torch import load_file

        if self.run_dir is None or not (self.run_dir / "train_state.safetensors").is_file():
            return False
        meta = json.loads((self.run_dir / "train_state.json").read_text())
        volatile = ["total_steps", "device", "checkpoint_every", "snapshot_every"]
        if meta["config"].get("collapse_guard") and not self.config.collapse_guard \
                and not meta.get("guard", {}).get("rollbacks"):
            # Switching the guard off is safe while it has rolled nothing back: it only watched, so the run so far
            # is bit-identical to one without it (module docstring). Not the other way: an unguarded run kept no
            # guard state to go on from.
            volatile.append("collapse_guard")
        saved = {k: v for k, v in meta["config"].items() if k not in volatile}
        current = {k: v for k, v in asdict(self.config).items() if k in saved}
        if saved != current:
            changed = sorted(k for k in saved if saved[k] != current.get(k))
            raise Refused(f"cannot resume {self.run_dir}: the configuration changed ({', '.join(changed)})")
        tensors = load_file(str(self.run_dir / "train_state.safetensors"))
        main = _unpack("", tensors, self.device)
        self.model.load_state_dict(main["model"])
        self.optimizer.load_state_dict({"state": main["optim"], "param_groups": meta["param_groups"]})
        self.guard_good = _unpack("guard.good.", tensors, self.device)
        self.guard_candidate = _unpack("guard.candidate.", tensors, self.device)
        self.guard.update(meta.get("guard", {}))
        self.generator.set_state(tensors["rng"])
        if self.sampler is not self.generator and "rng_device" in tensors:
            self.sampler.set_state(tensors["rng_device"])
        self.update, self.global_step = meta["update"], meta["global_step"]
        self._truncate_log()
        self.wall_clock_s = meta["wall_clock_s"]
        self.last_scores = tuple(meta.get("last_scores", self.last_scores))
        if "games.pos" in tensors:
            names = ("pos", "ori", "held", "objects", "pot_onions", "pot_tick", "timestep")
            self.games = State(**{name: tensors[f"games.{name}"].to(self.device) for name in names})
            self.learner_mask = tensors["games.learner_mask"].to(self.device)
            self.team_score = tensors["games.team_score"].to(self.device)
        return True
