"""Temporary: the background ablation run calls this path; the study is `batlab bat-ablation` (core.defense.ablation)."""
import argparse
from pathlib import Path

from core.defense.ablation import WORK, run_stage

parser = argparse.ArgumentParser()
parser.add_argument("stage")
parser.add_argument("--layout", required=True)
parser.add_argument("--work", type=Path, default=WORK)
parser.add_argument("--steps", type=int, default=250_000)
parser.add_argument("--patience", type=int, default=None)
parser.add_argument("--min-improvement", type=float, default=0.0)
parser.add_argument("--snapshots", action="store_true")
parser.add_argument("--candidates", nargs="*", default=[])
parser.add_argument("--methods", default="first-order")
a = parser.parse_args()
run_stage(a.stage, a.layout, a.work, steps=a.steps, patience=a.patience, min_improvement=a.min_improvement,
          snapshots=a.snapshots, candidates=a.candidates, methods=a.methods.split(","))
