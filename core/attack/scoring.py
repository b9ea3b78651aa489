"""Score every unit perturbation of a start state and combine the strongest: the one "score units, top k" path.

``score_units`` records the agent's trajectories and computes J (equation 4), the frequency and the filter flag of
every unit; ``strongest_states`` combines the kept units into the k states of the largest summed J (or J_exact). The
attack engine, the dashboard's live attack and BAT's perturbed set all go through these two.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch

from core.agents.network import ActorCritic
from core.agents.policy import LogitsPolicy
from core.attack.combine import strongest_combinations
from core.attack.config import AttackConfig
from core.attack.document import ScoredUnit
from core.attack.first_order import (
    exact_objective_scores,
    first_order_scores,
    probability_gradient,
    unit_deltas,
    unit_frequencies,
)
from core.attack.trajectories import Trajectories, collect_trajectories
from core.errors import Refused
from core.sim.layout import Layout
from core.sim.perturb import UnitPerturbation, enumerate_unit_perturbations
from core.sim.state import State, initial_state, validated_state


@dataclass
class UnitScores:
    """Every unit perturbation of the start state with its first-order score, frequency and filter flag."""

    units: list[UnitPerturbation]
    scores: torch.Tensor
    """J (U,) float64."""
    frequencies: torch.Tensor
    """(U,) float64."""
    filtered: torch.Tensor
    """(U,) bool: True = dropped by the frequency filter."""
    clean_trajectory_score: float
    """Mean team score of the recorded trajectories."""
    seconds: dict[str, float] = field(default_factory=dict)
    exact: torch.Tensor | None = None
    """J_exact (U,) float64, when asked for."""
    trajectories: Trajectories | None = None
    """The recorded trajectories, when asked to keep them (BAT's kick-start reuses them)."""
    cpu_seconds: float = 0.0
    """Process CPU seconds of the scoring (on a shared machine, what a one-thread run takes on an idle core)."""

    @property
    def kept(self) -> list[int]:
        return [i for i in range(len(self.units)) if not bool(self.filtered[i])]

    def scored_units(self) -> list[ScoredUnit]:
        """The units as the attack document lists them."""
        return [ScoredUnit(u, _finite(self.scores[i]), float(self.frequencies[i]), bool(self.filtered[i]),
                           None if self.exact is None else float(self.exact[i]))
                for i, u in enumerate(self.units)]

    @classmethod
    def from_scored(cls, scored: Sequence[ScoredUnit], *, clean_trajectory_score: float) -> UnitScores:
        """The unit scores back from a document's scored units (``scored_units``; float64 survives JSON exactly),
        so another budget's states combine without recording the trajectories again; J_exact when every unit has
        it."""
        exact = [u.j_exact for u in scored]
        return cls([u.unit for u in scored],
                   torch.tensor([math.nan if u.j is None else u.j for u in scored], dtype=torch.float64),
                   torch.tensor([u.frequency for u in scored], dtype=torch.float64),
                   torch.tensor([u.filtered for u in scored], dtype=torch.bool),
                   clean_trajectory_score=clean_trajectory_score,
                   exact=None if any(e is None for e in exact) or not scored else torch.tensor(exact,
                                                                                             dtype=torch.float64))


@dataclass
class TopStates:
    """The k strongest combinations of units: index tuples into ``UnitScores.units``, strongest first."""

    indices: list[tuple[int, ...]]
    combination: str
    """How they were found: exact enumeration or beam search."""
    summed: list[float]
    """Each state's summed score (J, or J_exact)."""
    unit_sets: list[list[UnitPerturbation]]


def check_start(layout: Layout, start_state: State | None) -> State:
    """The start state to attack (the standard start by default), validated; a single game."""
    state = initial_state(layout) if start_state is None else start_state
    if state.batch_size != 1:
        raise Refused(f"the start state must be a single game, got a batch of {state.batch_size}")
    return validated_state(layout, state)


GRADIENT_METHODS = ("first-order", "exact", "strongest")
"""The methods that need the attacked policy's logits (its gradients for J; the strongest attack's races sample
from them with common random numbers)."""


def black_box_reason(model: object, methods: Sequence[str]) -> str:
    return (f"{type(model).__name__} is a black-box policy with no logits: {', '.join(methods)} need the policy's "
            "input gradients; gradient-free methods work on it: random, random-f, search, transfer, and the ground "
            "truth and evaluation")


def _finite(value: torch.Tensor) -> float | None:
    """A unit's J, or None when there is none (a black-box policy's)."""
    number = float(value)
    return None if math.isnan(number) else number


def score_units(
    model: ActorCritic,
    layout: Layout,
    config: AttackConfig,
    *,
    start_state: State | None = None,
    device: str = "cpu",
    exact: bool = False,
    keep_trajectories: bool = False,
) -> UnitScores:
    """Record the agent's trajectories and compute J, the frequency and the filter flag of every unit
    (and J_exact with ``exact``; the trajectories stay on the result with ``keep_trajectories``)."""
    config.validate()
    base = check_start(layout, start_state)
    units = enumerate_unit_perturbations(layout, base)
    started, cpu_started = time.perf_counter(), time.process_time()
    trajectories = collect_trajectories(model, layout, games=config.trajectories, steps=config.trajectory_steps,
                                        start_state=base, seed=config.seed, device=device)
    collected = time.perf_counter()
    if isinstance(model, LogitsPolicy):
        gradient = probability_gradient(model, trajectories)
        deltas = unit_deltas(layout, base, units, horizon=config.trajectory_steps)
        scores = first_order_scores(gradient, deltas)
    else:  # a black box: no logits, no J; the frequencies (and the gradient-free methods) still hold
        scores = torch.full((len(units),), float("nan"), dtype=torch.float64)
        if exact:
            raise Refused(black_box_reason(model, ("exact",)))
    frequencies = unit_frequencies(layout, trajectories, units)
    done = time.perf_counter()
    result = UnitScores(
        units, scores, frequencies, frequencies > config.p_freq,
        clean_trajectory_score=sum(trajectories.scores) / len(trajectories.scores),
        seconds={"trajectories": round(collected - started, 3), "scores": round(done - collected, 3)},
        trajectories=trajectories if keep_trajectories else None,
    )
    if exact:
        result.exact = exact_objective_scores(model, layout, trajectories, units, horizon=config.trajectory_steps)
        result.seconds["exact_scores"] = round(time.perf_counter() - done, 3)
    result.cpu_seconds = round(time.process_time() - cpu_started, 3)
    return result


def strongest_states(scores: UnitScores, *, budget: int, k: int, exact: bool = False) -> TopStates:
    """The k strongest states of ``budget`` units over the units the frequency filter kept, by summed J (or by
    summed J_exact with ``exact``)."""
    values = scores.exact if exact else scores.scores
    if values is None:
        raise Refused("the exact objective was not computed: score the units with exact=True")
    chosen, how = strongest_combinations(scores.units, values, scores.kept, budget=budget, k=k)
    return TopStates(chosen, how, [float(values[list(c)].sum()) for c in chosen],
                     [[scores.units[i] for i in c] for c in chosen])
