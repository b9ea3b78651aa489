#!/usr/bin/env python3
"""Regenerate a sample of the committed results from scratch and compare them with what is committed.

Three kinds of figure are checked, each recomputed with the same seeds and settings as the committed one:
agent scores (a sidecar's ``evaluation``: 100 games x 800 steps, with the seed its protocol names), attack documents (the states and the
evaluation of each listed method, every unit's J) and Table I cells (``docs/results/defense-measurements.json``: No
attack, Random, Our attack). A structural change must leave all of them the same; the report says which differ.

Usage: python scripts/check_unchanged.py [--out docs/results/unchanged.md]   (about 9 minutes on 2 cores, 2026-12-18)
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
AGENT_SAMPLE = ("coordination_ring/sp-s0", "cross/sp-s2", "double_rings/fcp-s0", "double_counters/sp-s1",
                "matrix/bat_sp-s0", "clear_divider/divstart_sp-s0", "cross/radial_sp-s0")
ATTACK_SAMPLE = (("cross/sp-s0", ("first-order", "random", "random-f")),)
TABLE_SAMPLE = ("coordination_ring/bat_sp-s0",)


def close(a: float, b: float) -> bool:
    """Equal up to the rounding the documents were written with (sidecar means are rounded to 0.1)."""
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=0.051)


def check_agents(rows: list[tuple[str, str, str, bool]]) -> None:
    from core.agents.registry import load_agent
    from core.eval import evaluate
    from core.sim.layouts import load_layout

    for agent in AGENT_SAMPLE:
        model, meta = load_agent(agent)
        want = meta["evaluation"]
        seed = int(re.search(r"seed (\d+)", want["protocol"])[1])  # the protocol the sidecar's score was measured with
        result = evaluate(model, load_layout(meta["layout"]), games=100, steps=800, seed=seed)
        same = close(result.mean, want["mean"]) and close(result.se, want["se"])
        rows.append((f"agent score {agent}", f"{want['mean']:.2f} +- {want['se']:.3f}",
                     f"{result.mean:.2f} +- {result.se:.3f}", same))


def _attack(agent: str, methods: tuple[str, ...], config: dict) -> dict:
    from core.attack.engine import AttackConfig, run_attack

    return run_attack(agent, AttackConfig(**config), methods=methods).to_json()


def check_attacks(rows: list[tuple[str, str, str, bool]]) -> None:
    for agent, methods in ATTACK_SAMPLE:
        path = ROOT / "docs" / "results" / "attacks" / agent.replace("/", "__") / "attack.json"
        committed = json.loads(path.read_text())
        fresh = _attack(agent, methods, committed["config"])
        j_same = all(math.isclose(a["j"], b["j"], rel_tol=1e-6, abs_tol=1e-9)
                     for a, b in zip(committed["units"], fresh["units"], strict=True))
        rows.append((f"attack {agent}: J of {len(fresh['units'])} units", "committed", "recomputed", j_same))
        for name, want, got in [("no attack", committed["no_attack"], fresh["no_attack"])] + [
                (m, committed["methods"][m]["evaluation"], fresh["methods"][m]["evaluation"]) for m in methods]:
            same = close(want["mean"], got["mean"]) and close(want["se"], got["se"])
            if name != "no attack":
                same &= ([s["units"] for s in committed["methods"][name]["states"]]
                         == [s["units"] for s in fresh["methods"][name]["states"]])
            rows.append((f"attack {agent}: {name} (states and score)", f"{want['mean']:.2f} +- {want['se']:.3f}",
                         f"{got['mean']:.2f} +- {got['se']:.3f}", same))


def check_table(rows: list[tuple[str, str, str, bool]]) -> None:
    from core.agents.checkpoint import agent_paths

    cache = json.loads((ROOT / "docs" / "results" / "defense-measurements.json").read_text())
    for agent in TABLE_SAMPLE:
        sha = json.loads(agent_paths(agent)[1].read_text())["weights_sha256"]
        key = next(k for k in cache if k.startswith(f"{agent}@{sha}@"))
        config = json.loads(key.split("@", 2)[2])
        fresh = _attack(agent, ("first-order", "random"), config)
        got = {"No attack": fresh["no_attack"], "Random": fresh["methods"]["random"]["evaluation"],
               "Our attack": fresh["methods"]["first-order"]["evaluation"]}
        for cell, value in got.items():
            want = cache[key][cell]
            same = close(want["mean"], value["mean"]) and close(want["se"], value["se"])
            rows.append((f"Table I {agent}: {cell}", f"{want['mean']:.2f} +- {want['se']:.3f}",
                         f"{value['mean']:.2f} +- {value['se']:.3f}", same))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "unchanged.md")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    from core.sim.bench import machine_info

    started = time.monotonic()
    rows: list[tuple[str, str, str, bool]] = []
    for check in (check_agents, check_attacks, check_table):
        check(rows)
        print(f"[{time.monotonic() - started:6.0f} s] {check.__name__} done", file=sys.stderr, flush=True)
    machine = machine_info()
    differ = [r for r in rows if not r[3]]
    lines = ["# Unchanged results: a sample regenerated from scratch", "",
             "Regenerate: `python scripts/check_unchanged.py`", "",
             f"Machine: {machine.get('cpu')}, {machine.get('cores')} cores, torch {machine.get('torch')}; date "
             f"{machine.get('date')}; {time.monotonic() - started:.0f} s.", "",
             f"{len(rows) - len(differ)} of {len(rows)} figures are the same as committed.", "",
             "| figure | committed | recomputed | same |", "|---|---|---|---|"]
    lines += [f"| {name} | {want} | {got} | {'yes' if same else '**no**'} |" for name, want, got, same in rows]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
