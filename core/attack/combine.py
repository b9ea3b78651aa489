"""Combining unit perturbations into adversarial start states within the budget epsilon.

A state is a set of units with at most one unit per cell (so at most one per pot); its strength is the sum of its
units' first-order scores J. ``strongest_combinations`` returns the k distinct states of the largest summed J that
use the budget in full (exactly ``min(budget, cells available)`` units, like the random baselines): by exact
enumeration of every combination when there are at most ``max_enumerated`` of them, otherwise by beam search
(width ``beam_width``, default max(8k, 64)) over units added in order of decreasing J.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from core.errors import Refused
from core.sim.perturb import UnitPerturbation

MAX_ENUMERATED = 500_000


def _size(units: Sequence[UnitPerturbation], candidates: Sequence[int], budget: int) -> int:
    return min(budget, len({units[i].cell for i in candidates}))


def strongest_combinations(
    units: Sequence[UnitPerturbation],
    scores: torch.Tensor,
    candidates: Sequence[int],
    *,
    budget: int,
    k: int,
    max_enumerated: int = MAX_ENUMERATED,
    beam_width: int | None = None,
) -> tuple[list[tuple[int, ...]], str]:
    """The k strongest states over ``candidates`` (unit indices) as sorted index tuples, and the method used."""
    if budget < 1 or k < 1:
        raise Refused(f"budget and k must be at least 1, got {budget} and {k}")
    candidates = sorted(set(candidates), key=lambda i: (-float(scores[i]), i))
    size = _size(units, candidates, budget)
    if size == 0:
        return [], "none"
    cell_id = {cell: n for n, cell in enumerate(sorted({units[i].cell for i in candidates}))}
    cand = torch.tensor(candidates, dtype=torch.long)
    cells = torch.tensor([cell_id[units[i].cell] for i in candidates], dtype=torch.long)
    values = scores.double()[cand]
    if math.comb(len(candidates), size) <= max_enumerated:
        combos = torch.combinations(torch.arange(len(candidates)), r=size)
        if size > 1:
            c = cells[combos]
            distinct = torch.ones(len(combos), dtype=torch.bool)
            for a in range(size):
                for b in range(a + 1, size):
                    distinct &= c[:, a] != c[:, b]
            combos = combos[distinct]
        totals = values[combos].sum(1)
        # A stable sort over combinations generated in a fixed order: ties are resolved deterministically.
        order = torch.sort(-totals, stable=True).indices[:k]
        chosen = [tuple(sorted(cand[combos[r]].tolist())) for r in order.tolist()]
        return chosen, "enumeration"
    width = beam_width or max(8 * k, 64)
    beam: list[tuple[float, tuple[int, ...]]] = [(0.0, ())]
    for _ in range(size):
        expanded: dict[tuple[int, ...], float] = {}
        for total, members in beam:
            used = {int(cells[m]) for m in members}
            for position in range(len(candidates)):
                if position in members or int(cells[position]) in used:
                    continue
                key = tuple(sorted(members + (position,)))
                if key not in expanded:
                    expanded[key] = total + float(values[position])
        beam = sorted(((t, m) for m, t in expanded.items()), key=lambda e: (-e[0], e[1]))[:width]
    chosen = [tuple(sorted(int(cand[p]) for p in members)) for _, members in beam[:k]]
    return chosen, f"beam search (width {width})"


def random_combinations(
    units: Sequence[UnitPerturbation],
    candidates: Sequence[int],
    *,
    budget: int,
    k: int,
    generator: torch.Generator,
    max_tries: int = 100_000,
) -> list[tuple[int, ...]]:
    """k distinct random states of ``min(budget, cells)`` units drawn uniformly from ``candidates``, one per cell.

    Each state draws units uniformly without replacement and redraws when two share a cell. Fewer than k come back
    only when fewer distinct states exist (after ``max_tries`` draws).
    """
    if budget < 1 or k < 1:
        raise Refused(f"budget and k must be at least 1, got {budget} and {k}")
    candidates = sorted(set(candidates))
    size = _size(units, candidates, budget)
    if size == 0:
        return []
    found: list[tuple[int, ...]] = []
    seen: set[tuple[int, ...]] = set()
    for _ in range(max_tries):
        picks = torch.randperm(len(candidates), generator=generator)[:size].tolist()
        members = tuple(sorted(candidates[p] for p in picks))
        if len({units[i].cell for i in members}) < size or members in seen:
            continue
        seen.add(members)
        found.append(members)
        if len(found) == k:
            break
    return found
