#!/usr/bin/env python3
"""Measure a shipped FCP agent's cross-play score with each of its final partners and record it in its sidecar.

Usage: python scripts/fcp_cross_play.py coordination_ring/fcp-s0 [--games 100] [--steps 800]   (virtual environment
active). FCP agents trained since the cross-play evaluation existed record this at the end of training
(``core.training.fcp.cross_play_scores``, the same function); this fills it in for one trained before. The sidecar's
``cross_play`` entry is replaced; the weights and every other entry stay as they are.
"""

from __future__ import annotations

import argparse
import sys

import torch

from core.agents.checkpoint import agent_paths, load_agent, write_sidecar
from core.sim.layouts import load_layout
from core.training.fcp import cross_play_scores


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("agent", help="a shipped FCP agent id, e.g. coordination_ring/fcp-s0")
    parser.add_argument("--games", type=int, default=100)
    parser.add_argument("--steps", type=int, default=800)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        model, meta = load_agent(args.agent)
        if meta.get("algorithm") != "fcp" or not meta.get("partners"):
            raise ValueError(f"{args.agent} is not an FCP agent with a partner pool")
        finals = [p for p in meta["partners"] if not p.endswith(("-init", "-mid"))]
        partners = {p: load_agent(p)[0] for p in finals}
    except ValueError as error:
        print(error, file=sys.stderr)
        return 2
    meta["cross_play"] = cross_play_scores(model, load_layout(meta["layout"]), partners, games=args.games,
                                           steps=args.steps, seed=meta["seed"])
    write_sidecar(agent_paths(args.agent)[1], meta)
    for partner, result in meta["cross_play"].items():
        print(f"{args.agent} with {partner}: {result['mean']:.1f} +- {result['se']:.1f} ({result['protocol']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
