"""Time to a competent agent: self-play recipes trained one after the other, score against env steps and seconds.

``bench_time_to_agent`` trains each named recipe (``core.training.config.RECIPES``) on one layout from the same seed,
in this process, each bounded by env steps and by seconds, and records after every update the in-training score (the
mean team score of the episodes that finished in it, per ``horizon``-step episode), the env steps, the training
seconds (wall-clock) and the process's CPU seconds spent training (with one torch thread, close to what the run takes
on a quiet core even where other jobs paused or slowed it); the first step and second at which that score passes
each threshold; the protocol score (``core.eval``) of the policy at the first update past each threshold (``probe``),
and of the final policy. A benchmark measures and prints: nothing is asserted and nothing is written.

The default threshold 171 is the paper's Extra-SP clean score on coordination_ring (342 per 800-step game) halved, a
rough in-training proxy for it; the protocol probes say what the policy really scores then.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from typing import Any

import torch

from core.agents.network import ActorCritic, NetworkConfig
from core.errors import Refused
from core.eval import evaluate
from core.paper import paper_cell
from core.sim.bench import machine_info
from core.sim.layouts import load_layout
from core.training.config import RECIPES, recipe_config
from core.training.ppo import PPOTrainer


def first_past(curve: Sequence[dict[str, Any]], threshold: float) -> dict[str, Any] | None:
    """The first point of ``curve`` whose score reached ``threshold`` (its steps and seconds), or None."""
    for point in curve:
        if point["score"] is not None and point["score"] >= threshold:
            return {"threshold": threshold, "steps": point["steps"], "seconds": point["seconds"],
                    "cpu_seconds": point.get("cpu_seconds")}
    return None


def train_recipe_curve(
    layout_name: str,
    recipe: str,
    *,
    seed: int = 0,
    max_steps: int | None = None,
    max_seconds: float | None = None,
    thresholds: Sequence[float] = (),
    probe: bool = True,
    eval_games: int = 100,
    eval_steps: int = 800,
    settings: dict[str, Any] | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Train ``recipe`` (with ``settings`` over it) until its own total_steps, ``max_steps`` or ``max_seconds`` of
    training; its learning curve, threshold crossings, protocol probes and final protocol score."""
    config = recipe_config(recipe, seed=seed, **(settings or {}))
    layout = load_layout(layout_name)
    torch.manual_seed(seed)
    model = ActorCritic(NetworkConfig(height=layout.height, width=layout.width))
    trainer = PPOTrainer(layout, model, config)
    curve: list[dict[str, Any]] = []
    probes: list[dict[str, Any]] = []
    pending = sorted(thresholds)
    eval_seconds = eval_cpu_seconds = 0.0
    cpu_start = time.process_time()

    def protocol() -> dict[str, float]:
        nonlocal eval_seconds, eval_cpu_seconds
        start, cpu = time.perf_counter(), time.process_time()
        result = evaluate(trainer.model, layout, games=eval_games, steps=eval_steps, seed=seed, device=config.device)
        seconds = time.perf_counter() - start
        eval_seconds += seconds
        eval_cpu_seconds += time.process_time() - cpu
        return {"mean": round(result.mean, 2), "se": round(result.se, 2), "seconds": round(seconds, 2)}

    def record(update: dict[str, Any]) -> None:
        score = update["charts/episode_score"]
        point = {"update": update["update"], "steps": update["global_step"],
                 "seconds": round(update["perf/wall_clock_s"], 3),
                 "cpu_seconds": round(time.process_time() - cpu_start - eval_cpu_seconds, 3),
                 "score": None if math.isnan(score) else round(score, 2)}  # NaN: no episode finished yet
        curve.append(point)
        while probe and pending and point["score"] is not None and point["score"] >= pending[0]:
            probes.append({"threshold": pending.pop(0), "steps": point["steps"], "seconds": point["seconds"],
                           "cpu_seconds": point["cpu_seconds"], "protocol": protocol()})
        if progress is not None:
            progress({"recipe": recipe, **point})

    trainer.progress = record
    steps_cap = max_steps if max_steps is not None else config.total_steps
    seconds_cap = max_seconds if max_seconds is not None else float("inf")
    trainer.train(should_stop=lambda: trainer.global_step >= steps_cap or trainer.wall_clock_s >= seconds_cap)
    final = protocol()
    return {
        "recipe": recipe,
        "config": asdict(config),
        "steps": trainer.global_step,
        "train_seconds": round(trainer.wall_clock_s, 2),
        "train_cpu_seconds": curve[-1]["cpu_seconds"] if curve else 0.0,
        "steps_per_s": round(trainer.global_step / max(trainer.wall_clock_s, 1e-9)),
        "finished_recipe": trainer.update >= config.num_updates,
        "first_past": [first_past(curve, t) for t in sorted(thresholds)],
        "probes": probes,
        "final": final,
        "eval_seconds": round(eval_seconds, 2),
        "curve": curve,
    }


def bench_time_to_agent(
    layout_name: str = "coordination_ring",
    *,
    recipes: Sequence[str] = ("fast", "shipped"),
    seed: int = 0,
    max_steps: int | None = None,
    max_seconds: float | None = 300.0,
    thresholds: Sequence[float] | None = None,
    probe: bool = True,
    eval_games: int = 100,
    eval_steps: int = 800,
    settings: dict[str, Any] | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Each recipe of ``recipes`` trained in turn (same layout, seed and bounds; ``settings`` over every one of them,
    e.g. a tiny horizon for a test) and the report: machine, target, each recipe's curve and figures."""
    unknown = [name for name in recipes if name not in RECIPES]
    if unknown or not recipes:
        raise Refused(f"unknown recipe(s) {unknown}; known: {', '.join(RECIPES)}")
    if max_steps is not None and max_steps < 1 or max_seconds is not None and max_seconds <= 0:
        raise Refused("max_steps must be at least 1 and max_seconds positive")
    cell = paper_cell("Extra SP", "No attack", layout_name)  # the paper's Table I: the target a fast recipe is held to
    target = None if cell is None else cell[0]
    horizon = recipe_config(recipes[0], **(settings or {})).horizon
    if thresholds is None:
        thresholds = (50.0, 100.0, 150.0) + ((round(target * horizon / eval_steps, 1),) if target else ())
    runs = [train_recipe_curve(layout_name, name, seed=seed, max_steps=max_steps, max_seconds=max_seconds,
                               thresholds=thresholds, probe=probe, eval_games=eval_games, eval_steps=eval_steps,
                               settings=settings, progress=progress) for name in recipes]
    return {
        "benchmark": "time-to-agent",
        "machine": machine_info(),
        "layout": layout_name,
        "seed": seed,
        "bounds": {"max_steps": max_steps, "max_seconds": max_seconds},
        "target": {"protocol_score": target, "games": eval_games, "steps": eval_steps,
                   "training_proxy": round(target * horizon / eval_steps, 1) if target else None},
        "thresholds": list(thresholds),
        "runs": runs,
    }


def format_time_to_agent(report: dict[str, Any]) -> str:
    """A few lines per recipe: steps, seconds, final protocol score, and when each threshold was first passed."""
    m, target = report["machine"], report["target"]
    lines = [f"batlab time to agent, {m['date']}, {m['cpu']} ({m['cores']} cores, torch {m['torch']}, "
             f"{m['torch_threads']} threads), {report['layout']}, seed {report['seed']}"
             + (f"; target {target['protocol_score']:g} ({target['games']} x {target['steps']})"
                if target["protocol_score"] else "")]
    for run in report["runs"]:
        final = run["final"]
        lines.append(f"  {run['recipe']}: {run['steps']:,} steps in {run['train_seconds']:.0f} s "
                     f"({run['steps_per_s']:,} steps/s), protocol score {final['mean']:.1f} +- {final['se']:.1f}")
        for crossing in run["first_past"]:
            if crossing is not None:
                lines.append(f"    training score >= {crossing['threshold']:g} at {crossing['steps']:,} steps, "
                             f"{crossing['seconds']:.0f} s")
        for item in run["probes"]:
            p = item["protocol"]
            lines.append(f"    protocol at the first update past {item['threshold']:g}: {p['mean']:.1f} +- {p['se']:.1f}")
    return "\n".join(lines)


def curve_figure(reports: Sequence[dict[str, Any]], *, seconds: str = "seconds"):
    """Score against env steps and against training seconds (``seconds``: "seconds" for wall-clock, "cpu_seconds"
    for CPU time), one line per recipe and seed of ``reports`` (each a ``bench_time_to_agent`` report on one layout),
    the target's in-training proxy dashed; the protocol probes and final scores, scaled to a training episode's
    length, as markers."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=1, cols=2, subplot_titles=("score against env steps", "score against training seconds"),
                        shared_yaxes=True)
    colours = {"fast": "#1f77b4", "shipped": "#d62728"}
    for report in reports:
        for run in report["runs"]:
            name = f"{run['recipe']} s{report['seed']}"
            colour = colours.get(run["recipe"])
            scale = run["config"]["horizon"] / report["target"]["steps"]
            marks = [*run["probes"], {"steps": run["steps"], "seconds": run["train_seconds"],
                                      "cpu_seconds": run["train_cpu_seconds"], "protocol": run["final"]}]
            for column, key in ((1, "steps"), (2, seconds)):
                fig.add_trace(go.Scatter(x=[p[key] for p in run["curve"]], y=[p["score"] for p in run["curve"]],
                                         mode="lines", name=name, legendgroup=name, showlegend=column == 1,
                                         line={"color": colour}), row=1, col=column)
                fig.add_trace(go.Scatter(
                    x=[m[key] for m in marks], y=[m["protocol"]["mean"] * scale for m in marks], mode="markers",
                    name=f"{name}: protocol score x {scale:g}", legendgroup=name, showlegend=column == 1,
                    marker={"color": colour, "symbol": "diamond", "size": 9}), row=1, col=column)
    proxy = reports[0]["target"]["training_proxy"] if reports else None
    if proxy is not None:
        for column in (1, 2):
            fig.add_hline(y=proxy, line_dash="dash", line_color="grey", row=1, col=column,
                          annotation_text=f"paper's Extra SP ({reports[0]['target']['protocol_score']:g}) / 2")
    fig.update_xaxes(title_text="env steps", row=1, col=1)
    fig.update_xaxes(title_text="training seconds" if seconds == "seconds" else "training CPU seconds", row=1, col=2)
    fig.update_yaxes(title_text="team score per training episode", row=1, col=1)
    layout_name = reports[0]["layout"] if reports else ""
    fig.update_layout(height=480, width=1300, title=f"Time to a competent agent, {layout_name} (self-play)")
    return fig
