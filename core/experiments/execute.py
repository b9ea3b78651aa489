"""What one task does, as a top-level function of plain arguments: the same call runs inline, in a local worker
process and in a Ray task. Returns a JSON-serialisable result.

``progress`` (a callback of event dicts) and ``cancel`` (a token with ``is_set()``) reach the long tasks that report
and stop (defend, evaluate) when the caller is in the same process: the dashboard's jobs run their task inline in
their own worker process.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from core.errors import Refused

Event = Callable[[dict[str, Any]], None]
StateEvaluator = Callable[[dict[str, Any], dict[str, Any]], dict[str, Any]]
"""(the task's params, one start state's entry) -> its evaluation (``mean``, ``se``, ...)."""


def execute(kind: str, params: dict[str, Any], context: dict[str, str], *, progress: Event | None = None,
            cancel=None, evaluate_state: StateEvaluator | None = None) -> dict[str, Any]:
    """Run one task. ``context``: ``agents_root`` (where agents are read and written), ``work_dir`` (training runs
    and job folders), ``out_dir`` (attack documents), ``threads`` (torch threads of this task); for a defend task
    optionally ``parent_root``, ``out_root`` and ``job_dir`` (where its parent is read, its agent written and its run
    kept: a dashboard job's own folder). ``evaluate_state`` replaces how an evaluate task plays one start state (the
    dashboard's service, which also stores it)."""
    import torch

    runners = {"train": _train, "attack": _attack, "defend": _defend, "measure": _measure, "evaluate": _evaluate}
    if kind not in runners:
        raise Refused(f"unknown task kind {kind!r}; choose from {sorted(runners)}")
    torch.set_num_threads(int(context.get("threads", 1)))
    started = time.perf_counter()
    hooks = {"progress": progress, "cancel": cancel, "evaluate_state": evaluate_state}
    result = runners[kind](params, context, **hooks)
    return {**result, "seconds": round(time.perf_counter() - started, 2)}


def _agent_result(agent: str, root: Path) -> dict[str, Any]:
    from core.agents.registry import read_sidecar

    sidecar = read_sidecar(agent, root=root)
    return {"agent": agent, "reused": False, "evaluation": sidecar["evaluation"],
            "weights_sha256": sidecar.get("weights_sha256")}


def _train(params: dict[str, Any], context: dict[str, str], *, progress: Event | None = None, cancel=None,
           **_hooks) -> dict[str, Any]:
    """An SP or FCP agent trained in ``<work_dir>/runs/<agent>`` (resumed when its state is there). SP reports each
    update to ``progress`` (stage ``train``) and stops at the next one when ``cancel`` is set (``JobCancelled``,
    the run left resumable)."""
    from core.defense.jobs import JobCancelled
    from core.training.fcp import train_fcp
    from core.training.ppo import PPOConfig
    from core.training.selfplay import train_selfplay

    root = Path(context["agents_root"])  # an agent that exists and may be reused never gets here (the runner)
    config = PPOConfig(**{"total_steps": params["steps"], "seed": params["seed"],
                          "device": context.get("device", "cpu"), **params["ppo"]})
    run_dir = Path(context["work_dir"]) / "runs" / params["agent"].replace("/", "__")
    resume = (run_dir / "train_state.safetensors").exists()
    common = {"run_dir": run_dir, "resume": resume, "out_dir": root, "eval_games": params["eval_games"],
              "eval_steps": params["eval_steps"]}
    if params["algorithm"] == "fcp":
        train_fcp(params["layout"], params["partners"], config, checkpoint_root=root,
                  self_play_share=params["self_play_share"],
                  self_play_share_start=params.get("self_play_share_start"), **common)
    else:
        def on_update(record: dict[str, Any]) -> None:
            progress({"stage": "train", "total_updates": config.num_updates, **record})

        stop = cancel.is_set if cancel is not None else None
        if train_selfplay(params["layout"], config, progress=on_update if progress else None, should_stop=stop,
                          **common) is None:
            raise JobCancelled(f"cancelled during training (of {config.num_updates} updates); its state is saved "
                               "and resume continues it")
    return _agent_result(params["agent"], root)


def _attack(params: dict[str, Any], context: dict[str, str], **_hooks) -> dict[str, Any]:
    from core.attack.engine import AttackConfig, run_attack
    from core.attack.report import write_outputs
    from core.experiments.committed import attack_summary
    from core.sim.layouts import load_layout

    result = run_attack(params["agent"], AttackConfig(**params["config"]), methods=params["methods"],
                        with_ground_truth=params["ground_truth"], root=Path(context["agents_root"]))
    out = Path(context["out_dir"]) / "attacks" / params["agent"].replace("/", "__")
    write_outputs(result, load_layout(result.layout), out)
    return attack_summary(result, out / "attack.json")


def _defend(params: dict[str, Any], context: dict[str, str], *, progress: Event | None = None, cancel=None,
            **_hooks) -> dict[str, Any]:
    """One defense run in ``<work_dir>/defense/<agent>`` (resumed when it is there), its agent written to
    ``out_root`` (default ``agents_root``); ``params["parent"]`` is read from ``parent_root`` (default
    ``agents_root``)."""
    from core.attack.engine import AttackConfig
    from core.defense.config import DefenseSpec, KickstartConfig
    from core.defense.jobs import run

    root = Path(context.get("parent_root", context["agents_root"]))
    out_root = Path(context.get("out_root", context["agents_root"]))
    spec = DefenseSpec(method=params["method"], agent=params["parent"], steps=params["steps"],
                       attack_states=params["attack_states"], random_states=params["random_states"],
                       kickstart=KickstartConfig(**params["kickstart"]), attack=AttackConfig(**params["attack"]),
                       ppo=params["ppo"], eval_games=params["eval_games"], eval_steps=params["eval_steps"],
                       **({"seed": params["seed"]} if "seed" in params else {}))
    job_dir = Path(context.get("job_dir") or Path(context["work_dir"]) / "defense" / params["agent"].replace("/", "__"))
    new_id = run(spec, progress, cancel, job_dir=job_dir, root=root, out_root=out_root)
    if params.get("agent") is not None and new_id != params["agent"]:
        raise RuntimeError(f"the defense wrote {new_id}, the grid expected {params['agent']}")
    return _agent_result(new_id, out_root)


def _measure(params: dict[str, Any], context: dict[str, str], **_hooks) -> dict[str, Any]:
    """No attack, Random and Our attack (white-box first-order on this agent): one agent's Table-I cells."""
    from core.agents.registry import read_sidecar
    from core.attack.engine import AttackConfig, run_attack
    from core.defense.table import document_cells

    root = Path(context["agents_root"])
    document = run_attack(params["agent"], AttackConfig(**params["config"]), methods=("first-order", "random"),
                          root=root)
    return {"agent": params["agent"], "cells": document_cells(document),
            "weights_sha256": (read_sidecar(params["agent"], root=root) or {}).get("weights_sha256")}


def play_state(params: dict[str, Any], entry: dict[str, Any], *, root: Path) -> dict[str, Any]:
    """The agent of ``params`` from the clean start with ``entry["units"]`` applied, with the evaluation protocol."""
    from core.agents.registry import load_agent
    from core.eval import evaluate
    from core.sim.layouts import load_layout
    from core.sim.perturb import apply_perturbations, units_from_json
    from core.sim.state import initial_state

    model, meta = load_agent(params["agent"], root=root)
    layout = load_layout(meta["layout"])
    partner = None if params.get("partner") is None else load_agent(params["partner"], root=root)[0]
    start = apply_perturbations(layout, initial_state(layout), units_from_json(entry.get("units") or []))
    result = evaluate(model, layout, games=params["games"], steps=params["steps"], start_states=[start],
                      seed=params["seed"], partner=partner)
    return {"mean": result.mean, "se": result.se, "games": params["games"], "steps": params["steps"]}


def _evaluate(params: dict[str, Any], context: dict[str, str], *, progress: Event | None = None, cancel=None,
              evaluate_state: StateEvaluator | None = None) -> dict[str, Any]:
    """``params["agent"]`` on each of ``params["states"]`` (``{"id", "units"}``; the clean start when empty) in turn;
    the states of ``params["done"]`` ({id: earlier result}) are not played again (a resumed job)."""
    from core.defense.jobs import JobCancelled

    def play(entry: dict[str, Any]) -> dict[str, Any]:
        return play_state(params, entry, root=Path(context["agents_root"]))

    evaluate_state = evaluate_state or (lambda _params, entry: play(entry))
    states = params.get("states") or [{"id": None, "units": []}]
    done = {str(k): v for k, v in (params.get("done") or {}).items()}
    results = []
    for index, entry in enumerate(states):
        if str(entry["id"]) in done:
            results.append(done[str(entry["id"])])
            continue
        if cancel is not None and cancel.is_set():
            raise JobCancelled(f"cancelled after {index} of {len(states)} scenarios")
        result = evaluate_state(params, entry)
        results.append(result)
        if progress is not None:
            progress({"stage": "evaluate", "scenario_id": entry["id"], "evaluation_id": result.get("id"),
                      "mean": result["mean"], "se": result["se"], "done": index + 1, "total": len(states)})
    return {"agent": params["agent"], "evaluations": results}
