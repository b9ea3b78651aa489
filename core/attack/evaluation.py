"""Adversarial start states evaluated with the protocol (``core.eval``): the attack document's ``Evaluation``."""

from __future__ import annotations

import time
from collections.abc import Sequence

from core.agents.network import ActorCritic
from core.attack.document import Evaluation, Score
from core.attack.scoring import check_start
from core.eval import evaluate
from core.sim.layout import Layout
from core.sim.perturb import UnitPerturbation, apply_perturbations
from core.sim.state import State


def unit_set_states(layout: Layout, base: State, unit_sets: Sequence[Sequence[UnitPerturbation]]) -> list[State]:
    """``base`` with each set of units applied."""
    return [apply_perturbations(layout, base, list(units)) for units in unit_sets]


def evaluate_unit_sets(
    model: ActorCritic,
    layout: Layout,
    sets: Sequence[Sequence[UnitPerturbation]],
    *,
    games: int,
    steps: int,
    seed: int,
    start_state: State | None = None,
    device: str = "cpu",
) -> Evaluation:
    """The evaluation protocol over every state (mean and s.e. over all games of all states, and per state); no
    sets: the start state itself."""
    base = check_start(layout, start_state)
    started = time.perf_counter()
    result = evaluate(model, layout, games=games, steps=steps, seed=seed, device=device,
                      start_states=unit_set_states(layout, base, sets) if sets else [base])
    return Evaluation(result.mean, result.se, games, steps, result.states,
                      [Score(s["mean"], s["se"]) for s in result.per_state], round(time.perf_counter() - started, 3))
