"""Attack benchmark: seconds to score every unit perturbation of one agent, and to evaluate its adversarial states.

A benchmark measures and prints; nothing here is asserted. Stages timed separately: recording the trajectories
(20 x 800 steps by default), scoring (the batched gradient pass, the unit deltas, J and the frequency filter),
combining (the k strongest states), and evaluating the k states with the full protocol (100 x 800 games each).
"""

from __future__ import annotations

import time
from typing import Any

from core.agents.registry import load_agent
from core.attack.config import AttackConfig
from core.attack.evaluation import evaluate_unit_sets
from core.attack.scoring import score_units, strongest_states
from core.sim.bench import machine_info
from core.sim.layouts import load_layout


def bench_attack(agent: str = "coordination_ring/sp-s0", config: AttackConfig = AttackConfig(),
                 *, evaluate_states: bool = True, device: str = "cpu") -> dict[str, Any]:
    model, meta = load_agent(agent, device=device)
    layout = load_layout(meta["layout"])
    score_units(model, layout, AttackConfig(trajectories=2, trajectory_steps=10), device=device)  # warm-up
    scores = score_units(model, layout, config, device=device)
    started = time.perf_counter()
    top = strongest_states(scores, budget=config.budget, k=config.k)
    combine_s = time.perf_counter() - started
    report: dict[str, Any] = {
        "benchmark": "attack",
        "machine": machine_info(),
        "device": device,
        "agent": agent,
        "layout": layout.name,
        "units": len(scores.units),
        "trajectories": f"{config.trajectories} x {config.trajectory_steps}",
        "trajectories_s": scores.seconds["trajectories"],
        "scoring_s": scores.seconds["scores"],
        "combination_s": round(combine_s, 4),
        "combination": top.combination,
        "score_every_unit_s": round(scores.seconds["trajectories"] + scores.seconds["scores"] + combine_s, 3),
    }
    if evaluate_states:
        sets = top.unit_sets
        result = evaluate_unit_sets(model, layout, sets, games=config.eval_games, steps=config.eval_steps,
                                    seed=config.seed, device=device)
        report.update({
            "evaluation": f"{len(sets)} states x {config.eval_games} games x {config.eval_steps} steps",
            "evaluation_s": result.seconds,
            "attacked_score": round(result.mean, 2),
        })
    return report


def format_attack(report: dict[str, Any]) -> str:
    m = report["machine"]
    lines = [
        f"batlab attack benchmark, {m['date']}, {m['cpu']} ({m['cores']} cores, torch {m['torch']}, "
        f"{m['torch_threads']} threads), device {report['device']}",
        f"{report['agent']}: {report['units']} unit perturbations, trajectories {report['trajectories']}",
        f"  record trajectories {report['trajectories_s']:.2f} s + score every unit {report['scoring_s']:.2f} s + "
        f"combine {report['combination_s']:.3f} s = {report['score_every_unit_s']:.2f} s",
    ]
    if "evaluation_s" in report:
        lines.append(f"  evaluate {report['evaluation']}: {report['evaluation_s']:.1f} s "
                     f"(attacked score {report['attacked_score']:.1f})")
    return "\n".join(lines)


def _timed(run, cpu: dict[str, float] | None = None, name: str = ""):
    """``run()``'s value and wall-clock seconds; its process CPU seconds into ``cpu[name]`` (on a shared machine the
    CPU seconds of a one-thread run are what the wall-clock would be on an idle core)."""
    started, cpu_started = time.perf_counter(), time.process_time()
    value = run()
    if cpu is not None:
        cpu[name] = round(time.process_time() - cpu_started, 3)
    return value, round(time.perf_counter() - started, 3)


def bench_strongest(agent: str = "coordination_ring/sp-s0", config: AttackConfig | None = None, *,
                    with_search: bool = True, evaluate_states: bool = True, device: str = "cpu") -> dict[str, Any]:
    """The strongest attack beside the search attack (the strongest before it) on one agent: each method's own
    seconds (the strongest's include scoring the units) and, ``evaluate_states``, the protocol's score of each's
    k states (100 x 800 each, timed apart) with the clean score."""
    from core.attack.search import search_attack
    from core.attack.strongest import strongest_attack

    config = config or AttackConfig()
    model, meta = load_agent(agent, device=device)
    layout = load_layout(meta["layout"])
    score_units(model, layout, AttackConfig(trajectories=2, trajectory_steps=10), device=device)  # warm-up
    cpu: dict[str, float] = {}
    scores, scoring_s = _timed(lambda: score_units(model, layout, config, device=device,
                                                   exact=config.strongest_prior == "exact"), cpu, "scoring")
    found, strongest_s = _timed(lambda: strongest_attack(model, layout, scores, config, device=device), cpu, "race")
    methods: dict[str, dict[str, Any]] = {"strongest": {
        "seconds": round(scoring_s + strongest_s, 3), "scoring_s": scoring_s, "search_s": strongest_s,
        "cpu_s": round(cpu["scoring"] + cpu["race"], 3), "game_steps": found.game_steps, "levels": found.levels,
        "states": found.indices}}
    if with_search:
        (chosen, _), search_s = _timed(lambda: search_attack(model, layout, scores.units, config, device=device),
                                       cpu, "search")
        methods["search"] = {"seconds": search_s, "cpu_s": cpu["search"], "states": chosen}
    report: dict[str, Any] = {"benchmark": "strongest", "machine": machine_info(), "device": device, "agent": agent,
                              "layout": layout.name, "units": len(scores.units), "methods": methods}
    if evaluate_states:
        def protocol(sets):
            return evaluate_unit_sets(model, layout, sets, games=config.eval_games, steps=config.eval_steps,
                                      seed=config.seed, device=device)
        clean = protocol([])
        report["clean"] = {"mean": round(clean.mean, 2), "se": round(clean.se, 2)}
        for entry in methods.values():
            result = protocol([[scores.units[i] for i in c] for c in entry["states"]])
            entry.update({"score": round(result.mean, 2), "se": round(result.se, 2),
                          "share_of_clean": round(result.mean / clean.mean, 4) if clean.mean else None,
                          "evaluation_s": result.seconds})
    for entry in methods.values():
        entry["states"] = [list(c) for c in entry["states"]]
    return report


def format_strongest(report: dict[str, Any]) -> str:
    m = report["machine"]
    clean = f", clean {report['clean']['mean']:.1f} +- {report['clean']['se']:.1f}" if "clean" in report else ""
    lines = [(f"batlab strongest-attack benchmark, {m['date']}, {m['cpu']} ({m['cores']} cores, torch {m['torch']}, "
              f"{m['torch_threads']} threads), device {report['device']}"),
             f"{report['agent']}: {report['units']} unit perturbations{clean}"]
    for name, entry in report["methods"].items():
        score = (f": score left {entry['score']:.1f} +- {entry['se']:.1f} ({entry['share_of_clean']:.1%} of clean; "
                 f"evaluated in {entry['evaluation_s']:.1f} s)") if "score" in entry else ""
        lines.append(f"  {name:<9} {entry['seconds']:6.1f} s ({entry['cpu_s']:.1f} CPU s){score}")
    return "\n".join(lines)
