"""``batlab bench bat``: BAT's parts timed on one agent, and each recipe's job time from them.

It measures, in one run: the perturbed set and the kick-start dataset; kick-start epochs the way they ran before
issue 26 (the student's first convolution as ``nn.Conv2d``) and now (the sparse first convolution with its
gradient), alternated so that both see the same machine; the fast recipe's kick-start to its early stop; each
recipe's fine-tune PPO updates (BAT's settings with the recipe's, its start states, float32); and one final
evaluation. A recipe's job
time is projected as perturbed set + dataset + kick-start + steps / fine-tune throughput + evaluation (the paper's
kick-start: its 100 epochs at the measured seconds per epoch); ``measure_job`` also runs the fast recipe's whole
job and reports its wall-clock. Nothing is asserted.
"""

from __future__ import annotations

import itertools
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from core.agents.registry import load_agent
from core.defense.config import BAT_RECIPES, DefenseSpec
from core.defense.jobs import finetune_config, mixture_start_fn, perturbed_start_set, run
from core.defense.kickstart import kickstart, kickstart_dataset, make_student
from core.errors import Refused
from core.eval import evaluate
from core.sim.bench import machine_info
from core.sim.layouts import load_layout
from core.sim.perturb import units_from_json
from core.training.ppo import PPOTrainer

TIMED_RECIPE = "fast"
"""The recipe whose kick-start runs to its early stop and whose whole job ``measure_job`` runs (the paper's is
projected from its epochs: a quarter of an hour)."""
CLOCKS = ("wall", "cpu")
"""Every duration is reported on both clocks: wall-clock (``time.perf_counter``), and the process's CPU time
(``time.process_time``), which with one torch thread is what the work takes on an idle machine (a process that waits
for a core spends none) -- on a shared machine the honest figure of the two."""


def _now() -> dict[str, float]:
    return {"wall": time.perf_counter(), "cpu": time.process_time()}


def _timed(fn) -> tuple[Any, dict[str, float]]:
    started = _now()
    value = fn()
    ended = _now()
    return value, {clock: ended[clock] - started[clock] for clock in CLOCKS}


def _epoch_seconds(teacher, data, config, *, epochs: int, repeats: int) -> dict[str, Any]:
    """Seconds per kick-start epoch of the old and new first convolution (the gaps between epoch reports after the
    first), alternated ``repeats`` times, and of the validation before epoch 1 (one call's time to its first report
    less one epoch)."""
    gaps: dict[str, dict[str, list[float]]] = {path: {c: [] for c in CLOCKS} for path in ("conv2d", "sparse")}
    first: dict[str, list[float]] = {c: [] for c in CLOCKS}
    timed = replace(config, epochs=epochs + 1, patience=None)
    for _ in range(repeats):
        for path, gap in gaps.items():
            marks = [_now()]
            kickstart(teacher, data, timed, sparse_first_conv=path == "sparse",
                      progress=lambda _event, marks=marks: marks.append(_now()))
            for clock in CLOCKS:
                gap[clock] += [b[clock] - a[clock] for a, b in itertools.pairwise(marks[1:])]
                first[clock].append(marks[1][clock] - marks[0][clock])
    result: dict[str, Any] = {"epochs_timed_per_path": epochs * repeats}
    for clock in CLOCKS:
        old, new = (statistics.median(gaps[path][clock]) for path in ("conv2d", "sparse"))
        result[clock] = {"old_conv2d_s_per_epoch": round(old, 3), "new_sparse_s_per_epoch": round(new, 3),
                         "speedup_per_epoch": round(old / new, 2),
                         "initial_validation_s": round(max(0.0, statistics.median(first[clock]) - new), 3)}
    return result


def _finetune_throughput(teacher, layout, spec: DefenseSpec, meta: dict[str, Any], perturbed, *, updates: int,
                         warmup: int) -> dict[str, Any]:
    """BAT's fine-tune (its PPO settings and start states, float32) timed over ``updates`` updates."""
    config = finetune_config(spec, meta, "cpu")
    trainer = PPOTrainer(layout, make_student(teacher), config, start_state_fn=mixture_start_fn(layout, perturbed,
                                                                                                 "cpu"))
    total = {clock: 0.0 for clock in CLOCKS}
    for index in range(warmup + updates):
        _, seconds = _timed(lambda: trainer.learn(trainer.collect()))
        if index >= warmup:
            total = {clock: total[clock] + seconds[clock] for clock in CLOCKS}
    steps = updates * config.steps_per_update
    return {"bf16": config.bf16, "updates_timed": updates, "steps_per_update": config.steps_per_update,
            **{clock: {"env_steps_per_s": round(steps / total[clock]), "s_per_update": round(total[clock] / updates, 3)}
               for clock in CLOCKS}}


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
    dataset), ``eval_steps`` and ``max_epochs`` (the fast recipe's kick-start) shrink the work for a quick check;
    the job's are 800, 800 and the recipe's."""
    if min(epochs, repeats, updates, trajectory_steps, eval_steps) < 1 or warmup < 0:
        raise Refused("epochs, repeats, updates and steps must be at least 1, warmup at least 0")
    teacher, meta = load_agent(agent)
    if not isinstance(teacher, torch.nn.Module):
        raise Refused(f"{agent} is a black-box policy: BAT fine-tunes a network")
    layout = load_layout(meta["layout"])
    timed = BAT_RECIPES[TIMED_RECIPE]
    base = DefenseSpec(method="bat", agent=agent, eval_steps=eval_steps)
    spec = timed.applied(base)
    epochs_cap = spec.kickstart.epochs if max_epochs is None else max_epochs
    spec = replace(spec, kickstart=replace(spec.kickstart, trajectory_steps=trajectory_steps, epochs=epochs_cap),
                   attack=replace(spec.attack, trajectory_steps=trajectory_steps))
    found, perturbed_s = _timed(lambda: perturbed_start_set(teacher, layout, spec))
    units = [units_from_json(u) for u in found.sets]
    data, dataset_s = _timed(lambda: kickstart_dataset(teacher, layout, units, spec.kickstart, seed=spec.seed,
                                                       trajectories=found.trajectories))
    epoch = _epoch_seconds(teacher, data, spec.kickstart, epochs=epochs, repeats=repeats)
    (_, summary), fast_kickstart_s = _timed(lambda: kickstart(teacher, data, spec.kickstart, seed=spec.seed))
    finetune = {recipe.name: _finetune_throughput(teacher, layout, recipe.applied(base), meta, found.sets,
                                                  updates=updates, warmup=warmup)
                for recipe in BAT_RECIPES.values()}  # each recipe's own PPO settings (fast: its update shape)
    _, evaluation_s = _timed(lambda: evaluate(teacher, layout, games=spec.eval_games, steps=spec.eval_steps))
    report = {
        "benchmark": "bat", "machine": machine_info(), "agent": agent, "layout": layout.name,
        "trajectory_steps": trajectory_steps, "eval_steps": eval_steps, "max_epochs": epochs_cap,
        "samples": int(data.clean.shape[0]), "kickstart_epoch": epoch, "finetune": finetune,
        f"{timed.name}_kickstart": {"epochs_run": summary["epochs_run"], "best_epoch": summary["best_epoch"],
                                      "early_stopped": summary["early_stopped"]},
    }
    for clock in CLOCKS:
        rates = {name: measured[clock]["env_steps_per_s"] for name, measured in finetune.items()}
        report[clock] = _projection(clock, epoch[clock], rates, timed.name, {
            "perturbed_set_s": perturbed_s[clock], "dataset_s": dataset_s[clock], "evaluation_s": evaluation_s[clock],
            "fast_kickstart_s": fast_kickstart_s[clock]})
    if measure_job:
        report["measured_job"] = {k: round(v, 1) for k, v in _measured_job(spec).items()}
    return report


def _projection(clock: str, epoch: dict[str, float], steps_per_s: dict[str, float], default: str,
                parts: dict[str, float]) -> dict[str, Any]:
    """Each recipe's job on one clock: perturbed set + dataset + kick-start + fine-tune (at the recipe's own measured
    env-steps/s) + evaluation."""
    fixed = parts["perturbed_set_s"] + parts["dataset_s"] + parts["evaluation_s"]
    paper_epochs = BAT_RECIPES["paper"].kickstart["epochs"]
    kickstart_s = {
        "paper_conv2d_before": epoch["initial_validation_s"] + paper_epochs * epoch["old_conv2d_s_per_epoch"],
        "paper_sparse_now": epoch["initial_validation_s"] + paper_epochs * epoch["new_sparse_s_per_epoch"],
        f"{default}_measured": parts["fast_kickstart_s"],
    }
    recipes = {}
    for recipe in BAT_RECIPES.values():
        ks = parts["fast_kickstart_s"] if recipe.name == default else kickstart_s["paper_sparse_now"]
        finetune_s = recipe.steps / steps_per_s[recipe.name]
        recipes[recipe.name] = {"steps": recipe.steps, "kickstart": recipe.kickstart, "kickstart_s": round(ks, 1),
                                "finetune_s": round(finetune_s, 1),
                                "projected_job_s": round(fixed + ks + finetune_s, 1)}
    before = fixed + kickstart_s["paper_conv2d_before"] + BAT_RECIPES["paper"].steps / steps_per_s["paper"]
    return {**{k: round(v, 2) for k, v in parts.items()},
            "kickstart_s": {k: round(v, 1) for k, v in kickstart_s.items()}, "recipes": recipes,
            "paper_job_before_projected_s": round(before, 1)}


def _measured_job(spec: DefenseSpec) -> dict[str, float]:
    """BAT's whole job with ``spec`` on both clocks (a fresh job folder, the agent written to a temporary root)."""
    with tempfile.TemporaryDirectory(prefix="batlab-bench-bat-") as folder:
        _, seconds = _timed(lambda: run(spec, job_dir=Path(folder) / "job", out_root=Path(folder) / "agents",
                                        resume=False))
    return {f"{clock}_s": value for clock, value in seconds.items()}


def format_bat(report: dict[str, Any]) -> str:
    machine = report["machine"]
    lines = [(f"BAT on {report['agent']} ({machine['cpu']}, {machine['torch_threads']} torch threads, "
              f"{machine['date']}); {report['samples']:,} kick-start samples; seconds as wall-clock / CPU")]
    wall, cpu = report["wall"], report["cpu"]
    both = lambda key: f"{wall[key]} / {cpu[key]} s"
    lines.append(f"  perturbed set {both('perturbed_set_s')}, dataset {both('dataset_s')}, "
                 f"final evaluation {both('evaluation_s')}")
    for clock in CLOCKS:
        epoch = report["kickstart_epoch"][clock]
        lines.append(f"  [{clock}] kick-start epoch {epoch['old_conv2d_s_per_epoch']} s before (nn.Conv2d), "
                     f"{epoch['new_sparse_s_per_epoch']} s now (sparse first convolution): "
                     f"{epoch['speedup_per_epoch']}x; fine-tune " + ", ".join(
                         f"{name} {measured[clock]['env_steps_per_s']:,}" for name, measured in report['finetune'].items())
                     + " env-steps/s")
        kickstarts = report[clock]["kickstart_s"].items()
        lines.append(f"  [{clock}] kick-start: " + ", ".join(f"{k} {v} s" for k, v in kickstarts))
        for name, recipe in report[clock]["recipes"].items():
            lines.append(f"  [{clock}] recipe {name}: {recipe['steps']:,} steps, kick-start {recipe['kickstart_s']} s "
                         f"+ fine-tune {recipe['finetune_s']} s -> job {recipe['projected_job_s']} s projected")
        lines.append(f"  [{clock}] the paper recipe before issue 26: {report[clock]['paper_job_before_projected_s']} s")
    if "measured_job" in report:
        job = report["measured_job"]
        lines.append(f"  the {TIMED_RECIPE} recipe's whole job, measured: {job['wall_s']} / {job['cpu_s']} s")
    return "\n".join(lines)
