#!/usr/bin/env python3
"""Fine-tune settings compared: the training score of a defense's PPO fine-tune over its first updates.

Usage: python scripts/finetune_probe.py [--agent coordination_ring/sp-s0] [--method divstart] [--lr 5e-4 --lr 1e-4]
[--steps 96000] [--set vf_coef=0.05 ...]   (virtual environment active; one torch thread per run, the runs one
after another)

For each learning rate (with the ``--set`` PPOConfig fields, else the fine-tune defaults of ``core.defense.jobs``):
a ``batlab defend`` job (``core.defense.jobs.run``) in a temporary folder, float32, its
training score per 400-step episode (the mean over the batch of games that ended) printed every fourth update, then
the evaluated score of the result (20 games x 800 steps). Nothing is written under checkpoints/.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

from core.defense.jobs import METHODS, DefenseSpec, run
from core.training.ppo import PPOConfig


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agent", default="coordination_ring/sp-s0")
    parser.add_argument("--method", default="divstart", choices=[m for m in METHODS if m != "radial"])
    parser.add_argument("--lr", type=float, action="append", help="learning rates (repeatable; default 5e-4, 1e-4)")
    parser.add_argument("--steps", type=int, default=96_000)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="another PPOConfig field for every run, e.g. vf_coef=0.05 (repeatable)")
    args = parser.parse_args(argv)
    rates = args.lr or [5e-4, 1e-4]
    if any(rate <= 0 for rate in rates) or args.steps <= 0:
        parser.error("learning rates and --steps must be positive")
    overrides = {}
    for item in args.set:
        field, _, value = item.partition("=")
        if field not in PPOConfig.__dataclass_fields__ or not value:
            parser.error(f"--set {item!r}: expected FIELD=VALUE with a PPOConfig field")
        kind = type(getattr(PPOConfig(), field))
        try:
            overrides[field] = (value.lower() in ("1", "true")) if kind is bool else kind(value)
        except ValueError:
            parser.error(f"--set {item!r}: {value!r} is not a {kind.__name__}")
    torch.set_num_threads(1)
    for rate in rates:
        scores: list[tuple[int, float]] = []

        def progress(event: dict, scores: list[tuple[int, float]] = scores) -> None:
            if event.get("stage") == "finetune" and "update" in event:
                scores.append((event["update"], event["charts/episode_score"]))

        spec = DefenseSpec(method=args.method, agent=args.agent, steps=args.steps, ppo={**overrides, "learning_rate": rate},
                           eval_games=20, eval_steps=800)
        started = time.perf_counter()
        with tempfile.TemporaryDirectory() as folder:
            try:
                agent = run(spec, progress, job_dir=Path(folder) / "job", out_root=Path(folder) / "agents",
                            resume=False)
            except ValueError as error:
                print(error, file=sys.stderr)
                return 2
            layout, name = agent.split("/")
            evaluation = json.loads((Path(folder) / "agents" / layout / f"{name}.json").read_text())["evaluation"]
        shown = " ".join(f"{update}:{score:.1f}" for update, score in scores[3::4])
        changed = "".join(f", {k} {v}" for k, v in overrides.items())
        print(f"{args.method} {args.agent} lr {rate:g}{changed}: training score by update {shown}; evaluated "
              f"{evaluation['mean']:.1f} +- {evaluation['se']:.1f} ({time.perf_counter() - started:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
