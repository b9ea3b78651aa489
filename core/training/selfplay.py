"""Self-play (SP) training: one policy plays both chefs, each chef on its own observation (the paper's SP agents)."""

from __future__ import annotations

import json
import math
import platform
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from core.agents.checkpoint import CHECKPOINT_ROOT, code_version, load_checkpoint, save_checkpoint
from core.agents.network import ActorCritic, NetworkConfig
from core.errors import Refused
from core.eval import evaluate
from core.sim.bench import machine_info
from core.sim.layouts import load_layout
from core.training.ppo import PPOConfig, PPOTrainer, with_snapshots

RUNS_ROOT = Path(__file__).resolve().parents[2] / "runs"


def hardware() -> str:
    device = "cpu"
    if torch.cuda.is_available():
        device = torch.cuda.get_device_name(0)
    cpu = machine_info()["cpu"]  # the CPU model (agents were trained on more than one kind of machine)
    return f"{cpu if cpu != 'unknown' else platform.machine()}, {torch.get_num_threads()} torch threads, {device}"


def train_selfplay(
    layout_name: str,
    config: PPOConfig,
    *,
    run_dir: Path | None = None,
    resume: bool = False,
    out_dir: Path = CHECKPOINT_ROOT,
    algorithm: str = "sp",
    eval_games: int = 100,
    eval_steps: int = 800,
    progress: Callable[[dict[str, Any]], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> Path | None:
    """Train an SP agent and write ``<out_dir>/<layout>/<algorithm>-s<seed>.safetensors`` (+ sidecar). When
    ``should_stop()`` ends the run early, its training state is saved in ``run_dir`` (resume continues from that
    update) and nothing is written: returns None."""
    layout = load_layout(layout_name)
    config = with_snapshots(config)  # FCP picks its partners' init and mid among them
    torch.manual_seed(config.seed)
    model = ActorCritic(NetworkConfig(height=layout.height, width=layout.width))
    run_dir = run_dir or RUNS_ROOT / layout_name / f"{algorithm}-s{config.seed}"
    trainer = PPOTrainer(layout, model, config, run_dir=run_dir, progress=progress)
    if resume:
        trainer.load_state()
    elif (run_dir / "train_state.safetensors").exists():
        raise Refused(f"{run_dir} already holds a training state: pass --resume to continue it or remove it")
    trainer.train(should_stop=should_stop)
    if trainer.update < config.num_updates:
        trainer.save_state()
        return None
    weights = out_dir / layout_name / f"{algorithm}-s{config.seed}.safetensors"
    evaluate_and_save(trainer, weights, {"algorithm": algorithm}, eval_games=eval_games, eval_steps=eval_steps)
    export_partner_checkpoints(run_dir, weights)
    return weights


def evaluate_and_save(
    trainer: PPOTrainer, weights: Path, extra: dict[str, Any], *, eval_games: int, eval_steps: int
) -> Path:
    """Evaluate a finished run with the evaluation protocol (self-play mode) and write its checkpoint + sidecar."""
    config = trainer.config
    start = time.perf_counter()
    result = evaluate(trainer.model, trainer.layout, games=eval_games, steps=eval_steps, seed=config.seed,
                      device=config.device)
    return save_checkpoint(weights, trainer.model, {
        "layout": trainer.layout.name,
        "seed": config.seed,
        "steps": trainer.global_step,
        **extra,
        "training_args": asdict(config),
        "wall_clock_s": round(trainer.wall_clock_s, 1),
        "collapse_rollbacks": trainer.guard["rollbacks"] if config.collapse_guard else None,
        "hardware": hardware(),
        "evaluation": {
            "protocol": f"{eval_games} games x {eval_steps} steps, self-play, sampled actions, seed {config.seed}",
            "mean": result.mean,
            "se": result.se,
            "seconds": round(time.perf_counter() - start, 1),
        },
        "code_version": code_version(),
    })


def choose_partner_snapshots(run_dir: Path) -> dict[str, Path]:
    """init / mid / final snapshot paths of one SP run (``ValueError`` when it kept no snapshots)."""
    sidecars = sorted((Path(run_dir) / "snapshots").glob("update-*.json"))
    if len(sidecars) < 2:
        raise Refused(f"{run_dir} kept fewer than two snapshots; train SP with snapshot_every > 0")
    entries = [(p.with_suffix(".safetensors"), json.loads(p.read_text())) for p in sidecars]
    init, final = entries[0], entries[-1]
    if init[1]["update"] != 0:
        raise Refused(f"{run_dir}: the first snapshot is not update 0")
    final_score = final[1].get("training_score") or 0.0
    middle = entries[1:-1] or [final]
    mid = min(middle, key=lambda e: abs((e[1].get("training_score") or 0.0) - final_score / 2))
    return {"init": init[0], "mid": mid[0], "final": final[0]}


def export_partner_checkpoints(run_dir: Path, agent_weights: Path) -> list[Path]:
    """Copy an SP run's init and mid snapshots next to its shipped agent as ``<agent>-init`` / ``<agent>-mid``."""
    chosen = choose_partner_snapshots(run_dir)
    written = []
    base = json.loads(agent_weights.with_suffix(".json").read_text())
    for level in ("init", "mid"):
        model, meta = load_checkpoint(chosen[level])
        target = agent_weights.with_name(f"{agent_weights.stem}-{level}.safetensors")
        score = meta.get("training_score")
        save_checkpoint(target, model, {
            "layout": base["layout"], "algorithm": f"{base['algorithm']}-{level}", "seed": base["seed"],
            "steps": meta["steps"], "partner_level": level, "parent": f"{base['layout']}/{agent_weights.stem}",
            "training_score": None if score is None or (isinstance(score, float) and math.isnan(score)) else score,
            "code_version": code_version(),
        })
        written.append(target)
    return written
