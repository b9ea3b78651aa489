"""What one task does, as a top-level function of plain arguments: the same call runs in a local worker process
and in a Ray task. Returns a JSON-serialisable result."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any


def execute(kind: str, params: dict[str, Any], context: dict[str, str]) -> dict[str, Any]:
    """Run one task. ``context``: ``agents_root`` (where agents are read and written), ``work_dir`` (training runs
    and job folders), ``out_dir`` (attack documents), ``threads`` (torch threads of this task)."""
    import torch

    torch.set_num_threads(int(context.get("threads", 1)))
    started = time.perf_counter()
    result = {"train": _train, "attack": _attack, "defend": _defend, "measure": _measure}[kind](params, context)
    return {**result, "seconds": round(time.perf_counter() - started, 2)}


def _sidecar(agent: str, root: Path) -> dict[str, Any] | None:
    from core.agents.checkpoint import agent_paths

    weights, sidecar = agent_paths(agent, root=root)
    return json.loads(sidecar.read_text()) if weights.is_file() and sidecar.is_file() else None


def _train(params: dict[str, Any], context: dict[str, str]) -> dict[str, Any]:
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
                  self_play_share=params["self_play_share"], **common)
    else:
        train_selfplay(params["layout"], config, **common)
    sidecar = _sidecar(params["agent"], root)
    return {"agent": params["agent"], "reused": False, "evaluation": sidecar["evaluation"],
            "weights_sha256": sidecar.get("weights_sha256")}


def _attack(params: dict[str, Any], context: dict[str, str]) -> dict[str, Any]:
    from core.attack.engine import AttackConfig, run_attack
    from core.attack.report import write_outputs
    from core.sim.layouts import load_layout

    result = run_attack(params["agent"], AttackConfig(**params["config"]), methods=params["methods"],
                        with_ground_truth=params["ground_truth"], root=Path(context["agents_root"]))
    out = Path(context["out_dir"]) / "attacks" / params["agent"].replace("/", "__")
    write_outputs(result, load_layout(result.layout), out)
    document = result.to_json()
    evaluations = {m: document["methods"][m].get("evaluation") for m in document["methods"]}
    keep = ("mean", "se")
    return {"agent": params["agent"], "document": str(out / "attack.json"),
            "no_attack": {k: document["no_attack"][k] for k in keep},
            "methods": {m: ({k: e[k] for k in keep} if e else None) for m, e in evaluations.items()},
            "spearman": {k: (document.get("ground_truth") or {}).get(f"spearman_{k}") for k in ("all", "kept")}}


def _defend(params: dict[str, Any], context: dict[str, str]) -> dict[str, Any]:
    from core.attack.engine import AttackConfig
    from core.defense.jobs import DefenseSpec, run
    from core.defense.kickstart import KickstartConfig

    root = Path(context["agents_root"])
    spec = DefenseSpec(method=params["method"], agent=params["parent"], steps=params["steps"],
                       attack_states=params["attack_states"], random_states=params["random_states"],
                       kickstart=KickstartConfig(**params["kickstart"]), attack=AttackConfig(**params["attack"]),
                       ppo=params["ppo"], eval_games=params["eval_games"], eval_steps=params["eval_steps"])
    job_dir = Path(context["work_dir"]) / "defense" / params["agent"].replace("/", "__")
    new_id = run(spec, job_dir=job_dir, root=root, out_root=root)
    if new_id != params["agent"]:
        raise RuntimeError(f"the defense wrote {new_id}, the grid expected {params['agent']}")
    sidecar = _sidecar(new_id, root)
    return {"agent": new_id, "reused": False, "evaluation": sidecar["evaluation"],
            "weights_sha256": sidecar.get("weights_sha256")}


def _measure(params: dict[str, Any], context: dict[str, str]) -> dict[str, Any]:
    from core.attack.engine import AttackConfig
    from core.defense.reproduce import measure

    return {"agent": params["agent"], "cells": measure(params["agent"], AttackConfig(**params["config"]),
                                                       root=Path(context["agents_root"]))}
