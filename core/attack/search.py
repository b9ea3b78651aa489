"""The search attack: a black-box beam search over units, scored by real rollouts (a stronger reference than the
first-order attack, whose gap to it is measured, not guessed)."""

from __future__ import annotations

from collections.abc import Sequence

from core.agents.network import ActorCritic
from core.attack.config import AttackConfig
from core.attack.evaluation import unit_set_states
from core.attack.scoring import check_start
from core.eval import evaluate
from core.sim.layout import Layout
from core.sim.perturb import UnitPerturbation
from core.sim.state import State


def expand(beam: Sequence[tuple[int, ...]], units: Sequence[UnitPerturbation],
           pool: Sequence[int] | None = None) -> list[tuple[int, ...]]:
    """Every state of the beam with one more unit (of ``pool``, default every unit, in its order) on a cell it does
    not use, each combination once, in order; the search and the strongest attack's beams grow by it."""
    candidates: list[tuple[int, ...]] = []
    seen: set[tuple[int, ...]] = set()
    for members in beam:
        used = {units[m].cell for m in members}
        for index in range(len(units)) if pool is None else pool:
            if index in members or units[index].cell in used:
                continue
            key = tuple(sorted(members + (index,)))
            if key not in seen:
                seen.add(key)
                candidates.append(key)
    return candidates


def search_attack(
    model: ActorCritic,
    layout: Layout,
    units: Sequence[UnitPerturbation],
    config: AttackConfig,
    *,
    start_state: State | None = None,
    device: str = "cpu",
) -> tuple[list[tuple[int, ...]], list[float]]:
    """Black-box beam search: add one unit at a time, keeping the ``search_beam`` states of the lowest rollout score.

    Every candidate is scored by ``search_games`` games of ``eval_steps`` steps (all candidates of a level in one
    batched evaluation). Returns the k best states of the last level and their search scores.
    """
    base = check_start(layout, start_state)
    beam: list[tuple[int, ...]] = [()]
    scored: list[tuple[float, tuple[int, ...]]] = []
    for _ in range(min(config.budget, len({u.cell for u in units}))):
        candidates = expand(beam, units)
        if not candidates:
            break
        result = evaluate(model, layout, games=config.search_games, steps=config.eval_steps, seed=config.seed,
                          device=device,
                          start_states=unit_set_states(layout, base, [[units[i] for i in c] for c in candidates]))
        scored = sorted(((s["mean"], c) for s, c in zip(result.per_state, candidates, strict=True)),
                        key=lambda e: (e[0], e[1]))
        beam = [c for _, c in scored[: config.search_beam]]
    top = scored[: config.k]
    return [c for _, c in top], [s for s, _ in top]
