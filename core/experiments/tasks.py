"""A spec expanded into tasks with dependencies: train -> attack, train -> defend -> measure.

Kinds: ``train`` (an SP or FCP agent; reused when it exists and the spec says so), ``attack`` (the Figure-4 document
of one agent: every attack method of the spec and the ground truth), ``defend`` (one defense method from one agent),
``measure`` (No attack / Random / Our attack on an original or a defended agent, a Table-I cell). A task's key
hashes its kind, parameters and its dependencies' identities (see ``core.experiments.runner``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from typing import Any

from core.experiments.spec import ExperimentSpec


@dataclass(frozen=True)
class Task:
    id: str
    """Readable and unique in its grid, e.g. ``train:cross/sp-s0``."""
    kind: str
    params: dict[str, Any]
    deps: tuple[str, ...] = field(default_factory=tuple)


def task_key(task: Task, dep_identities: dict[str, str]) -> str:
    payload = json.dumps({"kind": task.kind, "params": task.params,
                          "deps": [dep_identities[d] for d in task.deps]}, sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def _train(spec: ExperimentSpec, layout: str, algorithm: str, seed: int) -> Task:
    ppo = {**spec.train.ppo, **spec.train.layout_ppo.get(layout, {})}
    if algorithm == "fcp":
        ppo = {**ppo, **spec.train.fcp_ppo}
    params: dict[str, Any] = {
        "agent": f"{layout}/{algorithm}-s{seed}", "layout": layout, "algorithm": algorithm, "seed": seed,
        "steps": spec.train.fcp_steps if algorithm == "fcp" else spec.train.sp_steps, "ppo": ppo,
        "reuse": spec.train.reuse, "eval_games": spec.eval_games, "eval_steps": spec.eval_steps,
    }
    deps: tuple[str, ...] = ()
    if algorithm == "fcp":
        params["partners"] = [f"{layout}/sp-s{s}" for s in spec.partners(layout)]
        params["self_play_share"] = spec.train.fcp_self_play_share
        deps = tuple(f"train:{p}" for p in params["partners"])
    return Task(f"train:{params['agent']}", "train", params, deps)


def expand(spec: ExperimentSpec) -> list[Task]:
    """Every task of the grid, dependencies before dependants."""
    tasks: dict[str, Task] = {}

    def add(task: Task) -> None:
        tasks.setdefault(task.id, task)

    config = asdict(spec.attack.config)
    agents: list[tuple[str, str, int]] = []
    for layout in spec.layouts:
        sp_seeds = sorted(set(spec.seeds) | (set(spec.partners(layout)) if "fcp" in spec.algorithms else set()))
        for seed in sp_seeds:
            add(_train(spec, layout, "sp", seed))
        if "sp" in spec.algorithms:
            agents += [(layout, "sp", s) for s in spec.seeds]
        if "fcp" in spec.algorithms:
            for seed in spec.fcp_seeds:
                add(_train(spec, layout, "fcp", seed))
            agents += [(layout, "fcp", s) for s in spec.fcp_seeds]
    for layout, algorithm, seed in agents:
        agent = f"{layout}/{algorithm}-s{seed}"
        same = [f"train:{layout}/{algorithm}-s{s}" for s in (spec.seeds if algorithm == "sp" else spec.fcp_seeds)]
        deps = tuple(dict.fromkeys([f"train:{agent}"] + (same if "transfer" in spec.attack.methods else [])))
        add(Task(f"attack:{agent}", "attack", {"agent": agent, "methods": list(spec.attack.methods),
                                                 "ground_truth": spec.attack.ground_truth, "config": config}, deps))
    defense = spec.defense
    measure_config = asdict(defense.attack)
    for layout in spec.layouts if defense.methods else ():  # no defense methods: no Table I to measure
        for algorithm in defense.algorithms:
            for seed in defense.seeds:
                parent = f"{layout}/{algorithm}-s{seed}"
                if f"train:{parent}" not in tasks:
                    add(_train(spec, layout, algorithm, seed))
                add(Task(f"measure:{parent}", "measure", {"agent": parent, "config": measure_config},
                         (f"train:{parent}",)))
                for method in defense.methods:
                    if method == "radial" and algorithm != "sp":
                        continue  # RADIAL trains from scratch in self-play: one row, named after the SP agent
                    child = f"{layout}/{method}_{algorithm}-s{seed}"
                    add(Task(f"defend:{child}", "defend", {
                        "agent": child, "parent": parent, "method": method, "steps": defense.steps,
                        "attack_states": defense.attack_states, "random_states": defense.random_states,
                        "kickstart": defense.kickstart, "ppo": defense.ppo, "attack": measure_config,
                        "reuse": spec.train.reuse, "eval_games": spec.eval_games, "eval_steps": spec.eval_steps,
                    }, (f"train:{parent}",)))
                    add(Task(f"measure:{child}", "measure", {"agent": child, "config": measure_config},
                             (f"defend:{child}",)))
    return list(tasks.values())
