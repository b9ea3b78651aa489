"""One job API for every defense: ``run(spec, progress, cancel)``, used by the CLI and the dashboard's worker.

Methods (the paper's "Defense" setup):

- ``bat``: perturbed set (top ``attack_states`` first-order states of the agent + ``random_states`` random feasible
  states) -> supervised kick-start (``core.defense.kickstart``) -> PPO fine-tuning from the kick-started policy,
  every episode starting from a state drawn uniformly from {clean start} + the perturbed set.
- ``extra``: PPO fine-tuning from the original agent, clean starts only (Extra training).
- ``divstart``: PPO fine-tuning from the original agent with BAT's start-state mixture, no kick-start (Diversified
  Start).
- ``radial``: RADIAL-PPO (``core.defense.ibp``) trained from scratch in self-play, as the paper did, with the SP
  recipe (shaped reward over the first 3/4 of the steps), without the collapse guard (RADIAL's own decline as
  epsilon grows is not a PPO collapse to undo).

Fine-tuning uses the shared PPO trainer with its default hyperparameters except three (the paper says only that
fine-tuning "uses similar hyperparameters"): no shaped reward (the agent is already trained; ``shaping_start = 0``), a
learning rate of ``FINETUNE_LEARNING_RATE`` = 1e-4 annealed to 0 (training: 5e-4), and a value-loss coefficient of
``FINETUNE_VF_COEF`` = 0.05 (training: 0.5). Why: a fine-tune starts on new start states with a converged policy, so
its value loss (about 60 on coordination_ring) dwarfs its policy loss (1e-4) and, through the shared trunk and the
gradient clip, the value regression drives the update. With the value coefficient 0.5, Diversified Start at 5e-4 and
BAT at 1e-4 on coordination_ring/sp-s0 lost their score over a few hundred thousand steps (119-149 down to 2-10 per
400 steps) until the collapse guard stopped them: the lower learning rate alone only delayed it. Measurements in
checkpoints/README.md. Every fine-tune is in self-play mode, also for FCP agents.
Stages report progress as dicts (``stage``: ``perturbed_set``, ``kickstart``, ``finetune``, ``evaluate``, ``done``); a
job stops between updates / epochs when ``cancel`` is set and continues from its job folder when run again
(``resume``). The final agent is written as ``<layout>/<method>_<parent algo>-s<parent seed>`` with a sidecar
recording the parent, the method, the perturbed set and the kick-start summary; checkpoint files are written to
temporary names and renamed, so a cancelled or failed job leaves no half-written agent.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from core.agents.checkpoint import CHECKPOINT_ROOT, agent_paths
from core.agents.network import ActorCritic, NetworkConfig
from core.agents.registry import load_agent, locate_agent
from core.attack.combine import random_combinations
from core.attack.scoring import score_units, strongest_states
from core.attack.trajectories import Trajectories
from core.defense.config import FINETUNE_LEARNING_RATE, FINETUNE_VF_COEF, DefenseSpec
from core.defense.ibp import radial_loss_hook
from core.defense.kickstart import finished_kickstart, kickstart, kickstart_dataset
from core.errors import Refused
from core.sim.layouts import load_layout
from core.sim.perturb import apply_perturbations, units_from_json
from core.sim.state import State, initial_state
from core.training.ppo import PPOConfig, PPOTrainer
from core.training.selfplay import RUNS_ROOT, evaluate_and_save

Progress = Callable[[dict[str, Any]], None]


class CancelToken:
    """Set it (from any thread) to stop a job at its next update or epoch boundary."""

    def __init__(self) -> None:
        self._event = threading.Event()

    def cancel(self) -> None:
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()


class JobCancelled(Exception):
    """Raised by ``run`` when the job stopped because its cancel token was set (it can be resumed)."""


def output_id(spec: DefenseSpec, meta: dict[str, Any]) -> str:
    return f"{meta['layout']}/{spec.method}_{meta['algorithm']}-s{meta['seed']}"


def default_job_dir(spec: DefenseSpec, meta: dict[str, Any]) -> Path:
    return RUNS_ROOT / "defense" / output_id(spec, meta).replace("/", "__")


@dataclass
class PerturbedSet:
    """BAT's perturbed start states (unit lists as JSON) and the teacher's trajectories that scoring recorded."""

    sets: list[list[dict]]
    trajectories: Trajectories | None


def perturbed_start_set(model: ActorCritic, layout, spec: DefenseSpec, *, device: str = "cpu") -> PerturbedSet:
    """The top ``attack_states`` first-order states of ``model`` plus ``random_states`` random feasible states."""
    scores = score_units(model, layout, spec.attack, device=device, keep_trajectories=True)
    budget = spec.attack.budget
    sets: list[list[dict]] = []
    if spec.attack_states:
        top = strongest_states(scores, budget=budget, k=spec.attack_states)
        sets += [[u.to_dict() for u in units] for units in top.unit_sets]
    if spec.random_states:
        generator = torch.Generator().manual_seed(spec.seed + 101)
        chosen = random_combinations(scores.units, range(len(scores.units)), budget=budget, k=spec.random_states,
                                     generator=generator)
        sets += [[scores.units[i].to_dict() for i in c] for c in chosen]
    if not sets:
        raise Refused("the perturbed set came out empty (no feasible unit perturbations on this layout?)")
    return PerturbedSet(sets, scores.trajectories)


def mixture_start_fn(layout, perturbed: list[list[dict]], device: str) -> Callable[[int, torch.Generator], State]:
    """Each game's start drawn uniformly from {clean start} + the perturbed start states."""
    clean = initial_state(layout, device=device)
    starts = [clean] + [apply_perturbations(layout, clean, units_from_json(units)) for units in perturbed]

    def start(num_games: int, rng: torch.Generator) -> State:
        picks = torch.randint(len(starts), (num_games,), generator=rng).tolist()
        return State.cat([starts[i] for i in picks])

    return start


def _emit(progress: Progress | None, event: dict[str, Any]) -> None:
    if progress is not None:
        progress(event)


def _open_job_dir(spec: DefenseSpec, job_dir: Path, resume: bool) -> None:
    """Create ``job_dir`` with the spec, or check that the job it holds is this one (and may be resumed)."""
    spec_path = job_dir / "spec.json"
    if spec_path.exists():
        if not resume:
            raise Refused(f"{job_dir} already holds a job: resume it or remove the folder")
        if json.loads(spec_path.read_text()) != json.loads(json.dumps(spec.to_dict())):
            raise Refused(f"{job_dir} holds a job with a different specification; remove it to start afresh")
    job_dir.mkdir(parents=True, exist_ok=True)
    spec_path.write_text(json.dumps(spec.to_dict(), indent=2))


def _perturbed_stage(teacher: ActorCritic, layout, spec: DefenseSpec, job_dir: Path, progress: Progress | None,
                     timings: dict[str, float], device: str) -> tuple[list[list[dict]], Trajectories | None]:
    """The perturbed set (read back from ``job_dir`` on a resume) and the teacher's games its scoring recorded on
    the CPU (None on a resume or on another device: the kick-start records on the CPU, and other devices' games are
    not the same games)."""
    set_path = job_dir / "perturbed_set.json"
    recorded = None
    if set_path.exists():
        perturbed = json.loads(set_path.read_text())
    else:
        started = time.perf_counter()
        _emit(progress, {"stage": "perturbed_set", "attack_states": spec.attack_states,
                         "random_states": spec.random_states})
        found = perturbed_start_set(teacher, layout, spec, device=device)
        perturbed = found.sets
        recorded = found.trajectories if torch.device(device).type == "cpu" else None
        set_path.write_text(json.dumps(perturbed))
        timings["perturbed_set_s"] = round(time.perf_counter() - started, 2)
    _emit(progress, {"stage": "perturbed_set", "states": perturbed})
    return perturbed, recorded


def _kickstart_stage(teacher: ActorCritic, layout, spec: DefenseSpec, perturbed: list[list[dict]],
                     recorded: Trajectories | None, job_dir: Path, progress: Progress | None,
                     stop: Callable[[], bool] | None) -> tuple[ActorCritic, dict[str, Any]]:
    """BAT's kick-started student (a finished kick-start in ``job_dir`` is read back) and its summary."""
    finished = finished_kickstart(job_dir, spec.kickstart, teacher)
    if finished is not None:
        student, summary = finished
    else:
        units = [units_from_json(u) for u in perturbed]
        data = kickstart_dataset(teacher, layout, units, spec.kickstart, seed=spec.seed, trajectories=recorded)
        student, summary = kickstart(teacher, data, spec.kickstart, seed=spec.seed, state_dir=job_dir,
                                     progress=progress, should_stop=stop)
    if student is None:
        raise JobCancelled(f"cancelled during the kick-start after epoch {summary['stopped_at_epoch']}")
    brief = {k: v for k, v in summary.items() if k != "history"}
    brief["epoch_seconds_total"] = round(sum(r["seconds"] for r in summary["history"]), 2)
    return student, brief


def finetune_config(spec: DefenseSpec, meta: dict[str, Any], device: str) -> PPOConfig:
    """The PPO settings of ``spec``'s training: a fine-tune's (module docstring) or RADIAL's from-scratch run."""
    if spec.method == "radial":
        # From scratch with the entropy schedule of the SP agent it is compared with (the larger layouts need
        # 0.1 -> 0.01 to learn at all; checkpoints/README.md), shaping over the first three quarters as for SP.
        # Without the collapse guard: a RADIAL run's score falls as epsilon grows, by the method's own doing, and
        # the guard would undo that and then stop the run (matrix's first run: rollbacks at 1.00M, 1.04M and 1.08M
        # steps as epsilon passed 1e-5, then TrainingCollapsed at 1.11M; README, "Defenses").
        parent_args = meta.get("training_args", {})
        defaults = {"shaping_horizon": max(1, spec.steps * 3 // 4), "collapse_guard": False,
                    **{k: parent_args[k] for k in ("ent_coef_start", "ent_coef_end") if k in parent_args}}
    else:
        defaults = {"shaping_start": 0.0, "learning_rate": FINETUNE_LEARNING_RATE, "vf_coef": FINETUNE_VF_COEF}
    return PPOConfig(**{**defaults, "total_steps": spec.steps, "seed": spec.seed, "device": device, **spec.ppo})


def run(
    spec: DefenseSpec,
    progress: Progress | None = None,
    cancel: CancelToken | None = None,
    *,
    job_dir: Path | None = None,
    root: Path = CHECKPOINT_ROOT,
    out_root: Path | None = None,
    resume: bool = True,
    device: str = "cpu",
) -> str:
    """Run (or resume) one defense job; returns the id of the agent it wrote."""
    spec.validate()
    teacher, meta = load_agent(spec.agent, root=root, device=device)
    if not isinstance(teacher, torch.nn.Module):
        raise Refused(f"{spec.agent} is a black-box policy ({type(teacher).__name__}): a defense fine-tunes a "
                      "network's weights, and it has none")
    layout = load_layout(meta["layout"])
    out_root = out_root or locate_agent(spec.agent, root=root)[0]  # an imported agent's defense is imported too
    new_id = output_id(spec, meta)
    job_dir = Path(job_dir) if job_dir is not None else default_job_dir(spec, meta)
    _open_job_dir(spec, job_dir, resume)
    stop = cancel.is_set if cancel is not None else None
    timings: dict[str, float] = {}

    perturbed: list[list[dict]] = []
    recorded: Trajectories | None = None
    if spec.method in ("bat", "divstart"):
        perturbed, recorded = _perturbed_stage(teacher, layout, spec, job_dir, progress, timings, device)
    extra: dict[str, Any] = {"algorithm": f"{spec.method}_{meta['algorithm']}", "parent": spec.agent,
                             "defense": spec.method, "defense_spec": spec.to_dict()}
    if perturbed:
        extra["perturbed_set"] = perturbed
    if spec.method == "bat":
        started = time.perf_counter()
        model, extra["kickstart"] = _kickstart_stage(teacher, layout, spec, perturbed, recorded, job_dir, progress,
                                                     stop)
        timings["kickstart_s"] = round(time.perf_counter() - started, 2)  # this call (a resume: only what was left)
    elif spec.method == "radial":
        torch.manual_seed(spec.seed)
        model = ActorCritic(NetworkConfig(height=layout.height, width=layout.width))
    else:
        model = teacher

    if not model.has_value:  # an imported policy-only network: PPO fits a fresh critic (see imports.imported)
        model.attach_critic(spec.seed)
    config = finetune_config(spec, meta, device)
    start_fn = mixture_start_fn(layout, perturbed, device) if perturbed else None
    hook = radial_loss_hook(clip_coef=config.clip_coef) if spec.method == "radial" else None

    def on_update(record: dict[str, Any]) -> None:
        _emit(progress, {"stage": "finetune", "total_updates": config.num_updates, **record})

    trainer = PPOTrainer(layout, model, config, run_dir=job_dir / "finetune", start_state_fn=start_fn,
                         loss_hook=hook, progress=on_update)
    if resume:
        trainer.load_state()
    trainer.train(should_stop=stop)
    if trainer.update < config.num_updates:
        raise JobCancelled(f"cancelled during fine-tuning after update {trainer.update} of {config.num_updates}")
    timings["finetune_s"] = round(trainer.wall_clock_s, 2)
    extra["defense_seconds"] = timings
    _emit(progress, {"stage": "evaluate", "games": spec.eval_games, "steps": spec.eval_steps})
    weights, _ = agent_paths(new_id, root=out_root)
    evaluate_and_save(trainer, weights, extra, eval_games=spec.eval_games, eval_steps=spec.eval_steps)
    sidecar = json.loads(weights.with_suffix(".json").read_text())
    _emit(progress, {"stage": "done", "agent": new_id, "evaluation": sidecar["evaluation"]})
    return new_id
