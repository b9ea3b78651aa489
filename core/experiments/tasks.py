"""A spec expanded into tasks with dependencies: train -> attack, train -> defend -> measure.

Kinds: ``train`` (an SP or FCP agent; reused when it exists and the spec says so), ``attack`` (the Figure-4 document
of one agent: every attack method of the spec and the ground truth), ``defend`` (one defense method from one agent),
``measure`` (No attack / Random / Our attack on an original or a defended agent, a Table-I cell) and ``evaluate``
(an agent on start states with the evaluation protocol; the dashboard's evaluation jobs, not part of a spec). A
task's key hashes its kind, parameters and its dependencies' identities (see ``core.experiments.runner``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.errors import Refused
from core.experiments.spec import AGENT_NAME, ExperimentSpec

KINDS = ("train", "attack", "defend", "measure", "evaluate")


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


def train_task(spec: ExperimentSpec, layout: str, algorithm: str, seed: int) -> Task:
    """The task training ``<layout>/<algorithm>-s<seed>`` with the spec's recipe (the dashboard's train job reads
    the shipped one from here)."""
    train = spec.train
    ppo = {**train.ppo, **train.layout_ppo.get(layout, {})}
    steps = train.layout_sp_steps.get(layout, train.sp_steps)
    if algorithm == "fcp":
        ppo, steps = {**ppo, **train.fcp_ppo}, train.fcp_steps
    params: dict[str, Any] = {
        "agent": f"{layout}/{algorithm}-s{seed}", "layout": layout, "algorithm": algorithm, "seed": seed,
        "steps": steps, "ppo": ppo, "reuse": train.reuse, "eval_games": spec.eval_games,
        "eval_steps": spec.eval_steps,
    }
    deps: tuple[str, ...] = ()
    if algorithm == "fcp":
        params["partners"] = [f"{layout}/sp-s{s}" for s in spec.partners(layout)]
        params["self_play_share"] = train.layout_fcp_self_play_share.get(layout, train.fcp_self_play_share)
        start = train.layout_fcp_self_play_share_start.get(layout, train.fcp_self_play_share_start)
        if start is not None:
            params["self_play_share_start"] = start
        deps = tuple(f"train:{p}" for p in params["partners"])
    return Task(f"train:{params['agent']}", "train", params, deps)


def _attacks(spec: ExperimentSpec, add, tasks: dict[str, Task]) -> None:
    config = spec.attack.config.to_key()
    agents: list[tuple[str, str, tuple[int, ...]]] = []
    for layout in spec.layouts if spec.algorithms else ():
        partners = set(spec.partners(layout)) if "fcp" in spec.algorithms else set()
        for seed in sorted(set(spec.sp_seeds(layout)) | partners):
            add(train_task(spec, layout, "sp", seed))
        if "sp" in spec.algorithms:
            agents.append((layout, "sp", spec.sp_seeds(layout)))
        if "fcp" in spec.algorithms:
            for seed in spec.fcp_seeds_of(layout):
                add(train_task(spec, layout, "fcp", seed))
            agents.append((layout, "fcp", spec.fcp_seeds_of(layout)))
    for layout, algorithm, seeds in agents:
        same = [f"train:{layout}/{algorithm}-s{s}" for s in seeds]  # the Transfer attack's sources
        for seed in seeds:
            agent = f"{layout}/{algorithm}-s{seed}"
            deps = tuple(dict.fromkeys([f"train:{agent}"] + (same if "transfer" in spec.attack.methods else [])))
            add(Task(f"attack:{agent}", "attack", {"agent": agent, "methods": list(spec.attack.methods),
                                                     "ground_truth": spec.attack.ground_truth, "config": config},
                     deps))


def _defenses(spec: ExperimentSpec, add, tasks: dict[str, Task]) -> None:
    defense = spec.defense
    measure_config = defense.attack.to_key()
    for layout in spec.layouts if defense.methods else ():  # no defense methods: no Table I to measure
        for name in spec.parents(layout):
            match = AGENT_NAME.match(name)
            algorithm, seed = match.group(1), int(match.group(2))
            parent = f"{layout}/{name}"
            if f"train:{parent}" not in tasks:
                add(train_task(spec, layout, algorithm, seed))
            # After the agent's own attack, when the grid has one: with the same settings its document holds the
            # cells (the runner reads them from it), whichever task would have finished first.
            attack = (f"attack:{parent}",) if f"attack:{parent}" in tasks else ()
            add(Task(f"measure:{parent}", "measure", {"agent": parent, "config": measure_config},
                     (f"train:{parent}", *attack)))
            for method in defense.methods:
                if method == "radial" and algorithm != "sp":
                    continue  # RADIAL trains from scratch in self-play: one row, named after the SP agent
                if algorithm not in defense.method_algorithms.get(method, (algorithm,)):
                    continue
                child = f"{layout}/{method}_{name}"
                add(Task(f"defend:{child}", "defend", {
                    "agent": child, "parent": parent, "method": method, "steps": defense.budget(method, layout),
                    "attack_states": defense.attack_states, "random_states": defense.random_states,
                    "kickstart": defense.kickstart, "ppo": defense.ppo, "attack": measure_config,
                    "reuse": spec.train.reuse, "eval_games": spec.eval_games, "eval_steps": spec.eval_steps,
                }, (f"train:{parent}",)))
                add(Task(f"measure:{child}", "measure", {"agent": child, "config": measure_config},
                         (f"defend:{child}",)))


def _shipped_measures(spec: ExperimentSpec, add, agents_root: Path) -> None:
    """A measure task for every agent of ``agents_root`` with a Table-I row (defended agents and their parents),
    keyed by its weights digest."""
    from core.agents.registry import list_agents
    from core.defense.table import table_agents

    config = spec.defense.attack.to_key()
    for agent, _method in table_agents(sorted(list_agents(root=agents_root), key=lambda a: a["id"]), spec.layouts):
        add(Task(f"measure:{agent['id']}", "measure", {"agent": agent["id"], "config": config,
                                                         "weights_sha256": agent.get("weights_sha256")}))


def expand(spec: ExperimentSpec, agents_root: Path | None = None) -> list[Task]:
    """Every task of the grid, dependencies before dependants. ``agents_root``: where the agents of a
    ``measure.shipped`` spec are found."""
    tasks: dict[str, Task] = {}

    def add(task: Task) -> None:
        tasks.setdefault(task.id, task)

    _attacks(spec, add, tasks)
    _defenses(spec, add, tasks)
    if spec.measure.shipped:
        if agents_root is None:
            raise Refused(f"spec {spec.name!r} measures the shipped agents: expand it with their agents_root")
        _shipped_measures(spec, add, agents_root)
    return list(tasks.values())
