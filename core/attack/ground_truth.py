"""The ground truth: the true score drop of every single unit by simulation, and Spearman(J, true drop).

A unit's true drop is the clean score minus the score from that unit's start state. Two protocols measure it with
one function, ``unit_drops``:

- the reference (``ground_truth``, the attack documents): ``ground_truth_games`` = 100 games of ``eval_steps`` = 800
  steps from the clean start and from each unit's start, independent draws (86-275 s per agent on two cores);
- the fast one (the dashboard's true-drop heatmap, ``batlab true-drops``): ``FAST_GAMES`` = 16 games of the whole
  800 steps from every start in one batch, with common random numbers (game g of every start draws its actions
  from the same uniforms, core.eval ``paired=True``), each drop's s.e. the paired one over the 16 game-by-game
  differences. Why these numbers (measured on three agents, two seeds each, docs/attack.md): every protocol tried
  (8, 16 or 32 games of 800 steps, 32 of 400, paired or not) ranked the units like the reference (Spearman
  0.90-0.99), so the cost decides: 16 x 800 keeps the reference's quantity (a unit that stalls the agent costs it
  points until the end of the game: 400 steps measure about half of it), has 1/sqrt(2) of 8 games' s.e., and is
  16% of the reference's game-steps (about 7 s on coordination_ring's 21 starts). Pairing the games changed neither
  the ranking nor, on average, the s.e. on those agents (the games of a start the agent reacts to part within a
  few steps); it costs nothing and makes each drop's s.e. the one of a difference measured game by game.

The rank correlations say how well J (and J_exact) order the units.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from core.agents.network import ActorCritic
from core.agents.policy import Policy
from core.attack.config import AttackConfig
from core.attack.document import GroundTruth, Score
from core.attack.evaluation import unit_set_states
from core.attack.scoring import UnitScores, check_start
from core.errors import Refused
from core.eval import evaluate, paired_differences
from core.sim.layout import Layout
from core.sim.perturb import UnitPerturbation
from core.sim.state import State

FAST_GAMES = 16
"""Games per start state of the fast true drop (paired: common random numbers across the starts)."""
FAST_STEPS = 800
"""Steps per game of the fast true drop: the whole protocol game (a stall costs points until the end)."""


@dataclass
class TrueDrops:
    """The ground truth's summary and every unit's true drop with its standard error."""

    summary: GroundTruth
    drops: list[float]
    drop_se: list[float]


@dataclass
class UnitDrops:
    """Every unit's score drop from one start state: the clean score (mean and s.e. over the games) minus the score
    from the start with the unit, and the drop's s.e. (paired over the games, or the unit's own s.e. unpaired)."""

    units: list[UnitPerturbation]
    clean: Score
    drops: list[float]
    drop_se: list[float]
    games: int
    steps: int
    seed: int
    paired: bool
    seconds: float

    def to_json(self) -> dict[str, Any]:
        return {"games": self.games, "steps": self.steps, "seed": self.seed, "paired": self.paired,
                "clean": self.clean.to_json(), "seconds": round(self.seconds, 3),
                "units": [{**u.to_dict(), "true_drop": d, "true_drop_se": se}
                          for u, d, se in zip(self.units, self.drops, self.drop_se, strict=True)]}


def unit_drops(
    policy: Policy,
    layout: Layout,
    units: Sequence[UnitPerturbation],
    *,
    start_state: State | None = None,
    games: int = FAST_GAMES,
    steps: int = FAST_STEPS,
    seed: int = 0,
    paired: bool = True,
    device: str = "cpu",
    progress: Callable[[float], None] | None = None,
) -> UnitDrops:
    """The score drop of every unit of ``units`` (one at a time) from ``start_state`` (default the standard start).

    ``paired``: the clean start and every unit's start in one batch with common random numbers, each drop and its
    s.e. over the game-by-game differences (the fast protocol). Unpaired: the reference protocol of the attack
    documents, the clean start and the units evaluated apart, the s.e. the unit's own (kept as they were measured).
    ``progress(fraction)`` follows the games played."""
    base = check_start(layout, start_state)
    started = time.perf_counter()
    starts = unit_set_states(layout, base, [[u] for u in units])
    options = {"games": games, "steps": steps, "seed": seed, "device": device}
    if paired:
        result = evaluate(policy, layout, start_states=[base, *starts], paired=True, progress=progress, **options)
        differences = paired_differences(result)[1:]
        clean = Score(**result.per_state[0])
        drops, drop_se = [d["mean"] for d in differences], [d["se"] for d in differences]
    else:
        share = 1 / (len(starts) + 1)  # the clean start's part of the games
        clean_result = evaluate(policy, layout, start_states=[base], **options,
                                progress=None if progress is None else lambda f: progress(share * f))
        clean = Score(clean_result.mean, clean_result.se)
        per_unit = evaluate(policy, layout, start_states=starts, **options,
                            progress=None if progress is None else lambda f: progress(share + (1 - share) * f))
        drops = [clean.mean - s["mean"] for s in per_unit.per_state]
        drop_se = [s["se"] for s in per_unit.per_state]
    return UnitDrops(list(units), clean, drops, drop_se, games, steps, seed, paired, time.perf_counter() - started)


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
    measured = unit_drops(model, layout, scores.units, start_state=start_state, games=config.ground_truth_games,
                          steps=config.eval_steps, seed=config.seed, paired=False, device=device)
    drops = measured.drops
    j = scores.scores.tolist()
    kept = scores.kept
    has_j = not any(math.isnan(v) for v in j)  # a black-box policy has no J, so nothing to correlate
    summary = GroundTruth(
        games=measured.games, steps=measured.steps, clean=measured.clean,
        spearman_all=_finite_or_none(spearman(j, drops)) if has_j else None,
        spearman_kept=_finite_or_none(spearman([j[i] for i in kept], [drops[i] for i in kept])) if has_j else None,
        seconds=round(measured.seconds, 3), exact=scores.exact is not None,
        spearman_exact_all=None if scores.exact is None else _finite_or_none(spearman(scores.exact.tolist(), drops)),
    )
    return TrueDrops(summary, drops, measured.drop_se)


def defined_spearman(x: Sequence[float | None], y: Sequence[float | None]) -> float | None:
    """Spearman(x, y), or None where it is undefined: a missing value on either side, or a constant side."""
    if not all(v is not None and math.isfinite(v) for v in (*x, *y)):
        return None
    return _finite_or_none(spearman(x, y))  # type: ignore[arg-type]


def rank_agreement(columns: dict[str, Sequence[float | None]]) -> dict[str, float | None]:
    """Spearman between every pair of named per-unit columns (``"J vs true drop"``, in the order given), None where
    it is undefined: a column missing a value (a black-box policy's J, J_exact not computed) or a constant side."""
    names = list(columns)
    out: dict[str, float | None] = {}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            out[f"{a} vs {b}"] = defined_spearman(columns[a], columns[b])
    return out
