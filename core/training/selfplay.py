"""Self-play (SP) training: one policy plays both chefs, each chef on its own observation (the paper's SP agents)."""

from __future__ import annotations

import platform
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable

import torch

from core.agents.checkpoint import CHECKPOINT_ROOT, code_version, save_checkpoint
from core.agents.network import ActorCritic, NetworkConfig
from core.eval import evaluate
from core.sim.layouts import load_layout
from core.training.ppo import PPOConfig, PPOTrainer

RUNS_ROOT = Path(__file__).resolve().parents[2] / "runs"


def hardware() -> str:
    device = "cpu"
    if torch.cuda.is_available():
        device = torch.cuda.get_device_name(0)
    return f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads, {device}"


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
) -> Path:
    """Train an SP agent and write ``<out_dir>/<layout>/<algorithm>-s<seed>.safetensors`` (+ sidecar)."""
    layout = load_layout(layout_name)
    torch.manual_seed(config.seed)
    model = ActorCritic(NetworkConfig(height=layout.height, width=layout.width))
    run_dir = run_dir or RUNS_ROOT / layout_name / f"{algorithm}-s{config.seed}"
    trainer = PPOTrainer(layout, model, config, run_dir=run_dir, progress=progress)
    if resume:
        trainer.load_state()
    elif (run_dir / "train_state.safetensors").exists():
        raise ValueError(f"{run_dir} already holds a training state: pass --resume to continue it or remove it")
    trainer.train()
    start = time.perf_counter()
    result = evaluate(trainer.model, layout, games=eval_games, steps=eval_steps, seed=config.seed, device=config.device)
    weights = out_dir / layout_name / f"{algorithm}-s{config.seed}.safetensors"
    save_checkpoint(
        weights,
        trainer.model,
        {
            "layout": layout_name,
            "algorithm": algorithm,
            "seed": config.seed,
            "steps": trainer.global_step,
            "training_args": asdict(config),
            "wall_clock_s": round(trainer.wall_clock_s, 1),
            "hardware": hardware(),
            "evaluation": {
                "protocol": f"{eval_games} games x {eval_steps} steps, sampled actions, seed {config.seed}",
                "mean": result.mean,
                "se": result.se,
                "seconds": round(time.perf_counter() - start, 1),
            },
            "code_version": code_version(),
        },
    )
    return weights
