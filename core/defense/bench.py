"""``batlab bench bat``: BAT's parts timed on one agent, and each recipe's job time from them.

It measures, in one run: the perturbed set and the kick-start dataset; kick-start epochs the way they ran before
issue 26 (the student's first convolution as ``nn.Conv2d``) and now (the sparse first convolution with its
gradient), alternated so that both see the same machine; the default recipe's kick-start to its early stop; the
fine-tune's PPO updates (BAT's own settings and start states, float32); and one final evaluation. A recipe's job
time is projected as perturbed set + dataset + kick-start + steps / fine-tune throughput + evaluation (the paper's
kick-start: its 100 epochs at the measured seconds per epoch); ``measure_job`` also runs the default recipe's whole
job and reports its wall-clock. Nothing is asserted.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from core.agents.registry import load_agent
from core.defense.config import BAT_RECIPES, DEFAULT_BAT_RECIPE, DefenseSpec
from core.defense.jobs import finetune_config, mixture_start_fn, perturbed_start_set, run
from core.defense.kickstart import kickstart, kickstart_dataset, make_student
from core.errors import Refused
from core.eval import evaluate
from core.sim.bench import machine_info
from core.sim.layouts import load_layout
from core.sim.perturb import units_from_json
from core.training.ppo import PPOTrainer


def _timed(fn):
    started = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - started


def _epoch_seconds(teacher, data, config, *, epochs: int, repeats: int) -> dict[str, Any]:
    """Seconds per kick-start epoch of the old and new first convolution, alternated ``repeats`` times."""
    per_epoch: dict[str, list[float]] = {"conv2d": [], "sparse": []}
    initial: list[float] = []
    timed = replace(config, epochs=epochs, patience=None)
    for _ in range(repeats):
        for path in per_epoch:
            (_, summary), seconds = _timed(lambda p=path: kickstart(teacher, data, timed,
                                                                    sparse_first_conv=p == "sparse"))
            epoch_seconds = [r["seconds"] for r in summary["history"][1:]]
            per_epoch[path] += epoch_seconds
            initial.append(seconds - sum(epoch_seconds))
    old, new = statistics.median(per_epoch["conv2d"]), statistics.median(per_epoch["sparse"])
    return {"epochs_timed_per_path": epochs * repeats, "old_conv2d_s_per_epoch": round(old, 3),
            "new_sparse_s_per_epoch": round(new, 3), "speedup_per_epoch": round(old / new, 2),
            "initial_validation_s": round(statistics.median(initial), 3)}


def _finetune_throughput(teacher, layout, spec: DefenseSpec, meta: dict[str, Any], perturbed, *, updates: int,
                         warmup: int) -> dict[str, Any]:
    """BAT's fine-tune (its PPO settings and start states, float32) timed over ``updates`` updates."""
    config = finetune_config(spec, meta, "cpu")
    trainer = PPOTrainer(layout, make_student(teacher), config, start_state_fn=mixture_start_fn(layout, perturbed,
                                                                                                 "cpu"))
    collect_s = learn_s = 0.0
    for index in range(warmup + updates):
        rollout, collect = _timed(trainer.collect)
        _, learn = _timed(lambda r=rollout: trainer.learn(r))
        if index >= warmup:
            collect_s, learn_s = collect_s + collect, learn_s + learn
    steps = updates * config.steps_per_update
    return {"bf16": config.bf16, "updates_timed": updates, "steps_per_update": config.steps_per_update,
            "env_steps_per_s": round(steps / (collect_s + learn_s)), "rollout_s_per_update": round(collect_s / updates, 3),
            "update_s_per_update": round(learn_s / updates, 3)}


def bench_bat(
    agent: str = "coordination_ring/sp-s0",
    *,
    epochs: int = 2,
    repeats: int = 2,
    updates: int = 4,
    warmup: int = 1,
    trajectory_steps: int = 800,
    eval_steps: int = 800,
    max_epochs: int | None = None,
    measure_job: bool = False,
) -> dict[str, Any]:
    """Time BAT's parts on ``agent`` (module docstring) and project each recipe's job; one torch thread is the
    dashboard job's (set it before calling). ``trajectory_steps`` (the perturbed set's scoring and the kick-start
    dataset), ``eval_steps`` and ``max_epochs`` (the default recipe's kick-start) shrink the work for a quick check;
    the job's are 800, 800 and the recipe's."""
    if min(epochs, repeats, updates, trajectory_steps, eval_steps) < 1 or warmup < 0:
        raise Refused("epochs, repeats, updates and steps must be at least 1, warmup at least 0")
    teacher, meta = load_agent(agent)
    if not isinstance(teacher, torch.nn.Module):
        raise Refused(f"{agent} is a black-box policy: BAT fine-tunes a network")
    layout = load_layout(meta["layout"])
    default = BAT_RECIPES[DEFAULT_BAT_RECIPE]
    spec = default.applied(DefenseSpec(method="bat", agent=agent, eval_steps=eval_steps))
    epochs_cap = spec.kickstart.epochs if max_epochs is None else max_epochs
    spec = replace(spec, kickstart=replace(spec.kickstart, trajectory_steps=trajectory_steps, epochs=epochs_cap),
                   attack=replace(spec.attack, trajectory_steps=trajectory_steps))
    found, perturbed_s = _timed(lambda: perturbed_start_set(teacher, layout, spec))
    units = [units_from_json(u) for u in found.sets]
    data, dataset_s = _timed(lambda: kickstart_dataset(teacher, layout, units, spec.kickstart, seed=spec.seed,
                                                       trajectories=found.trajectories))
    epoch = _epoch_seconds(teacher, data, spec.kickstart, epochs=epochs, repeats=repeats)
    (_, summary), fast_kickstart_s = _timed(lambda: kickstart(teacher, data, spec.kickstart, seed=spec.seed))
    finetune = _finetune_throughput(teacher, layout, spec, meta, found.sets, updates=updates, warmup=warmup)
    _, evaluation_s = _timed(lambda: evaluate(teacher, layout, games=spec.eval_games, steps=spec.eval_steps))
    fixed = perturbed_s + dataset_s + evaluation_s
    kickstart_s = {
        "old_paper_100_epochs_conv2d": epoch["initial_validation_s"] + 100 * epoch["old_conv2d_s_per_epoch"],
        "paper_100_epochs_sparse": epoch["initial_validation_s"] + 100 * epoch["new_sparse_s_per_epoch"],
        f"{default.name}_measured": fast_kickstart_s,
    }
    recipes = {}
    for recipe in BAT_RECIPES.values():
        ks = fast_kickstart_s if recipe.name == default.name else kickstart_s["paper_100_epochs_sparse"]
        finetune_s = recipe.steps / finetune["env_steps_per_s"]
        recipes[recipe.name] = {"steps": recipe.steps, "kickstart": recipe.kickstart, "kickstart_s": round(ks, 1),
                                "finetune_s": round(finetune_s, 1), "projected_job_s": round(fixed + ks + finetune_s, 1)}
    old_job = fixed + kickstart_s["old_paper_100_epochs_conv2d"] + BAT_RECIPES["paper"].steps / finetune[
        "env_steps_per_s"]
    report = {
        "benchmark": "bat", "machine": machine_info(), "agent": agent, "layout": layout.name,
        "trajectory_steps": trajectory_steps, "eval_steps": eval_steps, "max_epochs": epochs_cap,
        "perturbed_set_s": round(perturbed_s, 2), "dataset_s": round(dataset_s, 2), "samples": int(data.clean.shape[0]),
        "kickstart_epoch": epoch,
        "kickstart_s": {k: round(v, 1) for k, v in kickstart_s.items()},
        f"{default.name}_kickstart": {"epochs_run": summary["epochs_run"], "best_epoch": summary["best_epoch"],
                                      "early_stopped": summary["early_stopped"]},
        "finetune": finetune, "evaluation_s": round(evaluation_s, 2),
        "recipes": recipes, "old_paper_job_projected_s": round(old_job, 1),
    }
    if measure_job:
        report["measured_job_s"] = round(_measured_job(spec), 1)
    return report


def _measured_job(spec: DefenseSpec) -> float:
    """Wall-clock of BAT's whole job with ``spec`` (a fresh job folder, the agent written to a temporary root)."""
    with tempfile.TemporaryDirectory(prefix="batlab-bench-bat-") as folder:
        _, seconds = _timed(lambda: run(spec, job_dir=Path(folder) / "job", out_root=Path(folder) / "agents",
                                        resume=False))
    return seconds


def format_bat(report: dict[str, Any]) -> str:
    epoch, finetune = report["kickstart_epoch"], report["finetune"]
    machine = report["machine"]
    lines = [
        (f"BAT on {report['agent']} ({machine['cpu']}, {machine['torch_threads']} torch threads, {machine['date']}); "
         f"{report['samples']:,} kick-start samples"),
        (f"  perturbed set {report['perturbed_set_s']} s, dataset {report['dataset_s']} s, "
         f"final evaluation {report['evaluation_s']} s"),
        (f"  kick-start epoch: {epoch['old_conv2d_s_per_epoch']} s before (nn.Conv2d), "
         f"{epoch['new_sparse_s_per_epoch']} s now (sparse first convolution): {epoch['speedup_per_epoch']}x"),
        "  kick-start: " + ", ".join(f"{k} {v} s" for k, v in report["kickstart_s"].items()),
        f"  fine-tune: {finetune['env_steps_per_s']:,} env-steps/s (bf16 {finetune['bf16']})",
    ]
    for name, recipe in report["recipes"].items():
        lines.append(f"  recipe {name}: {recipe['steps']:,} steps, kick-start {recipe['kickstart_s']} s + fine-tune "
                     f"{recipe['finetune_s']} s -> job {recipe['projected_job_s']} s projected")
    lines.append(f"  the paper recipe before issue 26: {report['old_paper_job_projected_s']} s projected")
    if "measured_job_s" in report:
        lines.append(f"  the default recipe's whole job, measured: {report['measured_job_s']} s")
    return "\n".join(lines)
