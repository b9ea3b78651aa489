"""How often uniformly random joint actions earn any shaped reward, per layout: a rough measure of how hard PPO's
exploration is there before it has learned anything (checkpoints/README.md quotes it).

Usage: python scripts/exploration_rate.py [--games 64] [--steps 400] [--seed 0]
"""

from __future__ import annotations

import argparse

import torch

from core.sim.dynamics import step
from core.sim.layouts import load_layout
from core.sim.state import initial_state

PAPER_LAYOUTS = ("coordination_ring", "cross", "double_rings", "double_counters", "matrix", "clear_divider")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--games", type=int, default=64)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    generator = torch.Generator().manual_seed(args.seed)
    print(f"uniformly random joint actions, {args.games} games x {args.steps} steps from the standard start")
    print(f"{'layout':<20} {'games with a shaped reward':>28} {'shaped reward per game':>24}")
    for name in PAPER_LAYOUTS:
        layout = load_layout(name)
        state = initial_state(layout, args.games)
        shaped_total = torch.zeros(args.games)
        for _ in range(args.steps):
            actions = torch.randint(6, (args.games, 2), generator=generator)
            state, _, shaped = step(layout, state, actions)
            shaped_total += shaped.sum(1).float()
        rewarded = int((shaped_total > 0).sum())
        print(f"{name:<20} {f'{rewarded} of {args.games}':>28} {float(shaped_total.mean()):>24.2f}")


if __name__ == "__main__":
    main()
