"""Training and evaluation benchmarks: end-to-end PPO env-steps/s, and seconds for one evaluation cell.

A benchmark measures and prints; nothing here is asserted. ``bench_train`` runs the shipped PPO recipe (the
``PPOConfig`` defaults: 32 games x 100 steps per update, 4 epochs x 4 minibatches over both chefs' samples) with the
paper's network and reports env steps (one joint action in one game) per second of wall-clock, rollout and update
included, after warm-up updates. ``bench_eval`` times the evaluation protocol (``core.eval.evaluate``) for one cell.
"""

from __future__ import annotations

import time
from typing import Any

import torch

from core.agents.fast_path import fast_path
from core.agents.network import ActorCritic, NetworkConfig
from core.agents.registry import load_agent
from core.errors import Refused
from core.eval import evaluate
from core.sim.bench import machine_info
from core.sim.layouts import load_layout
from core.training.ppo import LossHook, PPOConfig, PPOTrainer


def bench_train(
    layout_name: str = "coordination_ring",
    *,
    updates: int = 8,
    warmup: int = 2,
    bf16: bool | None = None,
    device: str = "cpu",
    seed: int = 0,
    loss_hook: LossHook | None = None,
) -> dict[str, Any]:
    """Time ``updates`` PPO updates (after ``warmup`` untimed ones) of the default recipe on ``layout_name``.

    ``bf16=None``: autocast where the CPU has native bf16 (``core.agents.fast_path``).

    ``loss_hook``: a ``PPOTrainer`` loss hook to time with it (e.g. RADIAL-PPO's, ``core.defense.ibp``); the report
    names it under ``loss`` ("ppo" without one) and, for a ``functools.partial``, its settings under
    ``loss_settings`` (RADIAL's: kappa, eps_max, clip_coef, fixed_eps)."""
    if updates < 1 or warmup < 0:
        raise Refused(f"updates must be at least 1 and warmup at least 0, got {updates} and {warmup}")
    layout = load_layout(layout_name)
    if bf16 is None:
        bf16 = fast_path().bf16
    config = PPOConfig(total_steps=10**9, bf16=bf16, device=device, seed=seed)
    torch.manual_seed(seed)
    model = ActorCritic(NetworkConfig(height=layout.height, width=layout.width))
    trainer = PPOTrainer(layout, model, config, loss_hook=loss_hook)
    collect_s = learn_s = 0.0
    for index in range(warmup + updates):
        start = time.perf_counter()
        rollout = trainer.collect()
        middle = time.perf_counter()
        trainer.learn(rollout)
        end = time.perf_counter()
        if index >= warmup:
            collect_s += middle - start
            learn_s += end - middle
    steps = updates * config.steps_per_update
    return {
        "benchmark": "train",
        "machine": machine_info(),
        "device": device,
        "layout": layout_name,
        "bf16": bf16,
        "loss": _hook_name(loss_hook),
        "loss_settings": dict(getattr(loss_hook, "keywords", {})),
        "recipe": {"num_envs": config.num_envs, "rollout_steps": config.rollout_steps, "epochs": config.epochs,
                   "minibatches": config.minibatches},
        "updates_timed": updates,
        "env_steps": steps,
        "seconds": round(collect_s + learn_s, 3),
        "env_steps_per_s": round(steps / (collect_s + learn_s)),
        "rollout_s_per_update": round(collect_s / updates, 4),
        "update_s_per_update": round(learn_s / updates, 4),
    }


def _hook_name(loss_hook: LossHook | None) -> str:
    if loss_hook is None:
        return "ppo"
    return getattr(getattr(loss_hook, "func", loss_hook), "__name__", type(loss_hook).__name__)


def _bench_train_job(arguments: tuple[str, dict[str, Any], int]) -> dict[str, Any]:
    layout_name, options, threads = arguments
    torch.set_num_threads(threads)
    return bench_train(layout_name, **options)


def bench_train_jobs(
    layout_name: str = "coordination_ring", *, jobs: int = 2, threads: int = 1, seed: int = 0, **options: Any
) -> dict[str, Any]:
    """``jobs`` copies of ``bench_train`` (``options``: its keyword arguments) at once in separate processes,
    ``threads`` torch threads each, seeds ``seed``, ``seed + 1``, ...: the machine's total training throughput when
    it runs several trainers, as the queue spec does with --workers 2 --threads 1. The copies do the same work and start together, so
    their timed windows overlap."""
    import multiprocessing

    if jobs < 1 or threads < 1:
        raise Refused(f"jobs and threads must be at least 1, got {jobs} and {threads}")
    with multiprocessing.get_context("spawn").Pool(jobs) as pool:
        reports = pool.map(_bench_train_job, [(layout_name, {**options, "seed": seed + i}, threads)
                                              for i in range(jobs)])
    first = reports[0]
    return {
        **{k: first[k] for k in ("benchmark", "device", "layout", "bf16", "loss", "loss_settings", "recipe",
                                 "updates_timed")},
        "machine": {**machine_info(), "torch_threads": threads},
        "jobs": jobs,
        "threads_per_job": threads,
        "env_steps_per_s": sum(r["env_steps_per_s"] for r in reports),
        "per_job": [{k: r[k] for k in ("env_steps_per_s", "rollout_s_per_update", "update_s_per_update")}
                    for r in reports],
    }


def bench_eval(
    agent: str | None = "coordination_ring/sp-s0",
    *,
    layout_name: str | None = None,
    games: int = 100,
    steps: int = 800,
    repeats: int = 3,
    device: str = "cpu",
) -> dict[str, Any]:
    """Seconds for one evaluation cell (``games`` x ``steps``, sampled actions), best and mean of ``repeats``.

    ``agent=None`` times a freshly initialised network on ``layout_name`` (the same compute, a weaker policy).
    """
    if repeats < 1:
        raise Refused(f"repeats must be at least 1, got {repeats}")
    if agent is not None:
        model, meta = load_agent(agent, device=device)
        layout = load_layout(meta["layout"])
    elif layout_name is None:
        raise Refused("give an agent id or a layout")
    else:
        layout = load_layout(layout_name)
        torch.manual_seed(0)
        model = ActorCritic(NetworkConfig(height=layout.height, width=layout.width))
    evaluate(model, layout, games=2, steps=10, device=device)  # warm-up (oneDNN kernel selection)
    times, score = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = evaluate(model, layout, games=games, steps=steps, device=device)
        times.append(time.perf_counter() - start)
        score = (result.mean, result.se)
    return {
        "benchmark": "eval",
        "machine": machine_info(),
        "device": device,
        "agent": agent,
        "layout": layout.name,
        "games": games,
        "steps": steps,
        "repeats": repeats,
        "seconds_best": round(min(times), 3),
        "seconds_mean": round(sum(times) / len(times), 3),
        "score_mean": round(score[0], 2),
        "score_se": round(score[1], 2),
    }


def format_train(report: dict[str, Any]) -> str:
    m, r = report["machine"], report["recipe"]
    if "jobs" in report:
        each = ", ".join(f"{j['env_steps_per_s']:,}" for j in report["per_job"])
        return (
            f"batlab PPO training benchmark, {m['date']}, {m['cpu']} ({m['cores']} cores, torch {m['torch']}), "
            f"{report['jobs']} trainers at once with {report['threads_per_job']} torch threads each, device "
            f"{report['device']}, bf16 {report['bf16']}, loss {report['loss']}\n"
            f"{report['layout']}: {r['num_envs']} games x {r['rollout_steps']} steps per update, {r['epochs']} epochs "
            f"x {r['minibatches']} minibatches\n"
            f"{report['env_steps_per_s']:,} env-steps/s in total over {report['updates_timed']} updates ({each})"
        )
    return (
        f"batlab PPO training benchmark, {m['date']}, {m['cpu']} ({m['cores']} cores, torch {m['torch']}, "
        f"{m['torch_threads']} threads), device {report['device']}, bf16 {report['bf16']}, loss {report['loss']}\n"
        f"{report['layout']}: {r['num_envs']} games x {r['rollout_steps']} steps per update, {r['epochs']} epochs x "
        f"{r['minibatches']} minibatches\n"
        f"{report['env_steps_per_s']:,} env-steps/s over {report['updates_timed']} updates "
        f"(rollout {report['rollout_s_per_update']:.3f} s + update {report['update_s_per_update']:.3f} s per update)"
    )


def format_eval(report: dict[str, Any]) -> str:
    m = report["machine"]
    who = report["agent"] or f"a freshly initialised network on {report['layout']}"
    return (
        f"batlab evaluation benchmark, {m['date']}, {m['cpu']} ({m['cores']} cores, torch {m['torch']}, "
        f"{m['torch_threads']} threads), device {report['device']}\n"
        f"one cell = {report['games']} games x {report['steps']} steps of {who}: best {report['seconds_best']:.2f} s, "
        f"mean {report['seconds_mean']:.2f} s over {report['repeats']} (score {report['score_mean']:.1f} "
        f"+- {report['score_se']:.1f})"
    )
