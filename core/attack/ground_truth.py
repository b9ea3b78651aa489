"""The ground truth: the true score drop of every single unit by simulation, and Spearman(J, true drop).

A unit's true drop is the clean score minus the score from that unit's start state, both with the evaluation protocol
(``ground_truth_games`` games of ``eval_steps`` steps); the rank correlation says how well J orders the units.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

from core.agents.network import ActorCritic
from core.attack.config import AttackConfig
from core.attack.document import GroundTruth, Score
from core.attack.evaluation import unit_set_states
from core.attack.scoring import UnitScores, check_start
from core.errors import Refused
from core.eval import evaluate
from core.sim.layout import Layout
from core.sim.state import State


@dataclass
class TrueDrops:
    """The ground truth's summary and every unit's true drop with its standard error."""

    summary: GroundTruth
    drops: list[float]
    drop_se: list[float]


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _ranks(values: Sequence[float]) -> list[float]:
    """1-based ranks, ties given their average rank."""
    order = sorted(range(len(values)), key=lambda i: values[i])
    out = [0.0] * len(values)
    i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and values[order[j + 1]] == values[order[i]]:
            j += 1
        for m in range(i, j + 1):
            out[order[m]] = (i + j) / 2 + 1
        i = j + 1
    return out


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's rank correlation (average ranks for ties); NaN when either side is constant or n < 2."""
    if len(x) != len(y):
        raise Refused("spearman needs two sequences of the same length")
    if len(x) < 2:
        return float("nan")
    rx, ry = _ranks(list(x)), _ranks(list(y))
    mx, my = sum(rx) / len(rx), sum(ry) / len(ry)
    cov = sum((a - mx) * (b - my) for a, b in zip(rx, ry, strict=True))
    vx = sum((a - mx) ** 2 for a in rx)
    vy = sum((b - my) ** 2 for b in ry)
    if vx == 0 or vy == 0:
        return float("nan")
    return cov / math.sqrt(vx * vy)


def ground_truth(
    model: ActorCritic,
    layout: Layout,
    scores: UnitScores,
    config: AttackConfig,
    *,
    start_state: State | None = None,
    device: str = "cpu",
) -> TrueDrops:
    """True score drop of every single unit by simulation, and Spearman(J, drop) over all units and the kept ones."""
    base = check_start(layout, start_state)
    started = time.perf_counter()
    games, steps = config.ground_truth_games, config.eval_steps
    clean = evaluate(model, layout, games=games, steps=steps, start_states=[base], seed=config.seed, device=device)
    per_unit = evaluate(model, layout, games=games, steps=steps, seed=config.seed, device=device,
                        start_states=unit_set_states(layout, base, [[u] for u in scores.units]))
    drops = [clean.mean - s["mean"] for s in per_unit.per_state]
    j = scores.scores.tolist()
    kept = scores.kept
    has_j = not any(math.isnan(v) for v in j)  # a black-box policy has no J, so nothing to correlate
    summary = GroundTruth(
        games=games, steps=steps, clean=Score(clean.mean, clean.se),
        spearman_all=_finite_or_none(spearman(j, drops)) if has_j else None,
        spearman_kept=_finite_or_none(spearman([j[i] for i in kept], [drops[i] for i in kept])) if has_j else None,
        seconds=round(time.perf_counter() - started, 3), exact=scores.exact is not None,
        spearman_exact_all=None if scores.exact is None else _finite_or_none(spearman(scores.exact.tolist(), drops)),
    )
    return TrueDrops(summary, drops, [s["se"] for s in per_unit.per_state])
