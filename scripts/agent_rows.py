#!/usr/bin/env python3
"""Print the checkpoints/README.md rows of shipped agents, measured from their sidecars and training logs.

Usage: python scripts/agent_rows.py cross/sp-s3 [more agent ids]   (virtual environment active; run directories
default to runs/<layout>/<name>)

For each agent: its row of the agent table (budget, wall-clock, hardware, score, the paper's figure) and, for SP
agents, the rows of its -init and -mid partner checkpoints, for FCP agents a line of their cross-play scores; for a
defended agent, its row of the "Defended agents" table (parent, each stage's budget and wall-clock, score). The
wall-clock is the sidecar's; beside it ("capped"), the time with every update capped at twice the median update (its
env steps / its logged steps/s), which removes the time a run spent paused by tests.
Notes on a run (a pause, a resume) are for the writer to add.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path

from core.paper import paper_cell
from core.sim.layouts import RECONSTRUCTED_LAYOUTS

ROOT = Path(__file__).resolve().parent.parent

PAPER_ROWS = {"sp": "Extra SP", "fcp": "Extra FCP"}  # the paper's figure each algorithm is compared with


def paper_score(layout: str, algorithm: str) -> str:
    """The paper's "<Extra SP|FCP>, No attack" score for the layout, marked when our grid is a reconstruction."""
    cell = paper_cell(PAPER_ROWS.get(algorithm, ""), "No attack", layout)
    if cell is None:
        return "-"
    mean, _ = cell
    return f"{mean:.0f}" + (" (reconstructed grid)" if layout in RECONSTRUCTED_LAYOUTS else "")


def trained_on(sidecar: dict) -> str:
    hardware = sidecar.get("hardware", "")
    cpu = hardware.split(", ")[0]  # sidecars before 2026-12-13 17:20 UTC name only the architecture (x86_64)
    place = (f"this 2-core CPU machine (no GPU{'' if cpu in ('', 'x86_64') else '; ' + cpu})"
             if hardware.endswith(", cpu") else hardware)
    return place + (", bf16 autocast" if sidecar.get("training_args", {}).get("bf16") else "")


def capped_seconds(metrics: Path, steps_per_update: int) -> float | None:
    """Training time with every update's duration capped at twice the median update."""
    if not metrics.exists():
        return None
    times = []
    for line in metrics.read_text().splitlines():
        record = json.loads(line)
        speed = record.get("perf/steps_per_s")
        if speed and speed > 0 and math.isfinite(speed):
            times.append(steps_per_update / speed)
    if not times:
        return None
    cap = 2 * statistics.median(times)
    return sum(min(t, cap) for t in times)


def _threads(sidecar: dict) -> str:
    """" (N torch threads)" from the sidecar's hardware string, or "" when it names none."""
    threads = sidecar.get("hardware", "").split(", ")[1:2]
    return f" ({threads[0].replace('1 torch threads', '1 torch thread')})" if threads else ""  # the sidecar's plural


def _score(evaluation: dict) -> str:
    return f"{evaluation['mean']:.1f} +- {evaluation['se']:.1f}"


def defended_row(agent: str, sidecar: dict, root: Path) -> str:
    """The "Defended agents" row of a ``batlab defend`` agent: what it defends (with that agent's score), the budget
    of each stage, their wall-clocks, where it was trained and its score."""
    spec, method = sidecar["defense_spec"], sidecar["defense"]
    parent = sidecar["parent"]
    parent_path = root / parent.split("/")[0] / f"{parent.split('/')[1]}.json"
    parent_text = (f"{parent} ({_score(json.loads(parent_path.read_text())['evaluation'])})" if parent_path.exists()
                   else parent)
    starts = f"{spec['attack_states']} first-order + {spec['random_states']} random states"
    steps = f"{sidecar['steps']:,} env steps"
    if method == "bat":
        kick = sidecar.get("kickstart", {})
        budget = (f"BAT: perturbed set of {starts}; kick-start {spec['kickstart']['epochs']} epochs on "
                  f"{spec['kickstart']['trajectories']} x {spec['kickstart']['trajectory_steps']}-step trajectories"
                  f" (best validation epoch {kick.get('best_epoch', '-')}); PPO fine-tune {steps} on the clean + "
                  "perturbed start mixture")
    elif method == "divstart":
        budget = f"Diversified Start: PPO {steps} from the original on the clean + perturbed start mixture ({starts})"
    elif method == "extra":
        budget = f"Extra training: PPO {steps} from the original, clean starts"
    else:
        budget = (f"RADIAL-PPO from scratch in self-play: {steps}, kappa 0.5 (policy term only), epsilon 0 for the "
                  "first 10%, then exponential and linear to 1/255 at 80%")
        if not sidecar.get("training_args", {}).get("collapse_guard", True):
            budget += "; no collapse guard"
        elif not sidecar.get("collapse_rollbacks"):
            budget += "; collapse guard on, never triggered (the same run as without it)"
    if sidecar.get("collapse_rollbacks"):
        n = sidecar["collapse_rollbacks"]
        budget += f"; the collapse guard rolled the fine-tune back {n} time{'s' if n > 1 else ''}"
    stages = {"perturbed_set_s": "perturbed set", "kickstart_s": "kick-start", "finetune_s": "PPO"}
    seconds = sidecar.get("defense_seconds", {})
    clock = " + ".join(f"{what} {seconds[key]:,.0f} s" for key, what in stages.items() if key in seconds) or "-"
    clock += _threads(sidecar)
    precision = ", bf16 autocast for PPO" if sidecar.get("training_args", {}).get("bf16") else ", float32"
    place = trained_on({**sidecar, "training_args": {}}) + precision
    return f"| {agent} | {parent_text} | {budget} | {clock} | {place} | **{_score(sidecar['evaluation'])}** |"


def rows(agent: str, root: Path, runs: Path) -> list[str]:
    layout, _, name = agent.partition("/")
    sidecar_path = root / layout / f"{name}.json"
    if not sidecar_path.exists():
        raise ValueError(f"no shipped agent {agent!r} ({sidecar_path} is missing)")
    sidecar = json.loads(sidecar_path.read_text())
    if sidecar.get("defense"):
        return [defended_row(agent, sidecar, root)]
    args = sidecar.get("training_args", {})
    evaluation = sidecar["evaluation"]
    recipe = "PPO self-play" if sidecar["algorithm"] == "sp" else sidecar["algorithm"].upper()
    if sidecar.get("partners"):  # FCP: its pool's SP runs (each at init / mid / final) and its self-play share
        runs_of_pool = dict.fromkeys(p.split("/")[-1].removesuffix("-init").removesuffix("-mid")
                                     for p in sidecar["partners"])
        recipe += f", partners {' / '.join(runs_of_pool)} (init, mid, final)"
        if "self_play_share_start" in sidecar:
            recipe += (f", the share of games in self-play falling from {sidecar['self_play_share_start']:g} to "
                       f"{sidecar['self_play_share']:g} over {sidecar['self_play_share_horizon']:,} steps "
                       "(`--self-play-share-start`, `--self-play-share`)")
        elif sidecar.get("self_play_share"):
            recipe += f", {sidecar['self_play_share']:g} of the games in self-play (`--self-play-share`)"
    if args.get("ent_coef_start") != args.get("ent_coef_end"):
        recipe += f", entropy {args['ent_coef_start']:g} -> {args['ent_coef_end']:g}"
    wall = sidecar.get("wall_clock_s")
    capped = capped_seconds(runs / layout / name / "metrics.jsonl",
                            args["num_envs"] * args["rollout_steps"])
    clock = f"{wall:,.0f} s" if wall is not None else "-"
    if capped is not None and wall is not None and wall - capped > 0.05 * wall:
        clock += f" measured, {capped:,.0f} s capped"
    clock += _threads(sidecar)
    row = (f"| {agent} | {recipe} | {sidecar['steps']:,} env steps | {clock} | {trained_on(sidecar)} | "
           f"**{_score(evaluation)}** | {paper_score(layout, sidecar['algorithm'])} |")
    out = [row]
    if sidecar.get("cross_play"):  # FCP: a sentence for the FCP paragraph, not a table row
        first = next(iter(sidecar["cross_play"].values()))["protocol"]
        scores = ", ".join(f"{partner.split('/')[-1]} {r['mean']:.1f} +- {r['se']:.1f}"
                           for partner, r in sidecar["cross_play"].items())
        out.append(f"cross-play with the final partners ({first}): {scores}")
    for level in ("init", "mid"):
        partner = root / layout / f"{name}-{level}.json"
        if partner.exists():
            meta = json.loads(partner.read_text())
            what = ("the SP run at update 0 (random initialisation)" if level == "init" else
                    "the SP snapshot whose training score is closest to half the final")
            score = meta.get("training_score")
            score_text = "-" if score is None or level == "init" else f"{score:.1f}"
            out.append(f"| {agent}-{level} | {what} | {meta['steps']:,} | {score_text} |")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("agents", nargs="+", help="agent ids, e.g. cross/sp-s3")
    parser.add_argument("--root", type=Path, default=ROOT / "checkpoints", help="checkpoint root")
    parser.add_argument("--runs", type=Path, default=ROOT / "runs", help="run directories")
    args = parser.parse_args(argv)
    try:
        for agent in args.agents:
            print("\n".join(rows(agent, args.root, args.runs)))
    except ValueError as error:
        print(error, file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
