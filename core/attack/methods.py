"""The attack methods, registered by name: each produces its adversarial start states (and notes) from the shared
unit scores. ``METHODS`` lists them in registration order, the order ``batlab attack --method all`` runs them.

- ``first-order`` (ours, the paper's attack): the k strongest combinations of the units the frequency filter kept,
  by summed J.
- ``random``: k_random random feasible states of ``budget`` units.
- ``random-f``: the same over the units that survive the frequency filter.
- ``transfer``: the first-order states of the *other* agents of the same layout and algorithm.
- ``search``: a black-box beam search over units scored by real rollouts (``core.attack.search``).
- ``exact``: the k strongest combinations by J_exact, equation (3)'s objective without linearisation, to separate
  the cost of the first-order step from that of the objective.
- ``strongest``: cheap scores propose units, races of real games with common random numbers and successive halving
  decide, the first-order states raced beside them (``core.attack.strongest``); the fast successor of ``search``.

The random baselines draw from one generator shared by the whole attack, in method order: ``random`` before
``random-f`` when both run, as the committed documents were made.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from core.agents.checkpoint import CHECKPOINT_ROOT
from core.agents.network import ActorCritic
from core.agents.registry import list_agents, load_agent
from core.attack.combine import random_combinations
from core.attack.config import AttackConfig
from core.attack.scoring import UnitScores, score_units, strongest_states
from core.attack.search import search_attack
from core.attack.strongest import strongest_attack
from core.errors import Refused
from core.sim.layout import Layout
from core.sim.perturb import UnitPerturbation
from core.sim.state import State

Progress = Callable[[str], None]


@dataclass
class AttackContext:
    """What a method may use: the attacked agent, its layout and start state, the unit scores and the settings."""

    model: ActorCritic
    layout: Layout
    base: State
    scores: UnitScores
    config: AttackConfig
    generator: torch.Generator
    """The random baselines' generator, seeded once per attack with ``config.seed``."""
    agent_id: str
    meta: dict[str, Any]
    root: Path = CHECKPOINT_ROOT
    device: str = "cpu"
    say: Progress = lambda _message: None


@dataclass
class MethodStates:
    """A method's start states as unit lists and its notes (``MethodResult`` fields: combination, sources, ...)."""

    unit_sets: list[list[UnitPerturbation]]
    notes: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class AttackMethod:
    name: str
    produce: Callable[[AttackContext], MethodStates]
    needs_exact: bool | Callable[[AttackConfig], bool] = False
    """Needs J_exact of every unit (``score_units(exact=True)``), always or for the settings given."""
    filtered_only: bool = False
    """Draws only from the units the frequency filter kept."""

    def exact_needed(self, config: AttackConfig) -> bool:
        return self.needs_exact(config) if callable(self.needs_exact) else self.needs_exact


REGISTRY: dict[str, AttackMethod] = {}


def register(name: str, *, needs_exact: bool | Callable[[AttackConfig], bool] = False, filtered_only: bool = False):
    """Register ``produce(context) -> MethodStates`` as the attack method ``name``."""
    def decorate(produce: Callable[[AttackContext], MethodStates]) -> Callable[[AttackContext], MethodStates]:
        if name in REGISTRY:
            raise Refused(f"attack method {name!r} is registered twice")
        REGISTRY[name] = AttackMethod(name, produce, needs_exact, filtered_only)
        return produce
    return decorate


@register("first-order", filtered_only=True)
def first_order(context: AttackContext) -> MethodStates:
    top = strongest_states(context.scores, budget=context.config.budget, k=context.config.k)
    return MethodStates(top.unit_sets, {"combination": top.combination, "summed_j": top.summed})


def _random(context: AttackContext, pool: Sequence[int]) -> MethodStates:
    units = context.scores.units
    chosen = random_combinations(units, pool, budget=context.config.budget, k=context.config.k_random,
                                 generator=context.generator)
    return MethodStates([[units[i] for i in c] for c in chosen])


@register("random")
def random_states(context: AttackContext) -> MethodStates:
    return _random(context, range(len(context.scores.units)))


@register("random-f", filtered_only=True)
def random_filtered_states(context: AttackContext) -> MethodStates:
    return _random(context, context.scores.kept)


def other_agents(agent_id: str, meta: dict[str, Any], *, root=CHECKPOINT_ROOT) -> list[str]:
    """The shipped agents of the same layout and algorithm as ``agent_id`` (its sidecar ``meta``), itself excluded:
    the transfer attack's sources."""
    return [
        a["id"] for a in list_agents(root=root)
        if a["id"] != agent_id and a.get("layout") == meta["layout"] and a.get("algorithm") == meta["algorithm"]
    ]


@register("transfer")
def transfer(context: AttackContext) -> MethodStates:
    sources = other_agents(context.agent_id, context.meta, root=context.root)
    collected: list[list[UnitPerturbation]] = []
    for source in sources:
        context.say(f"transfer: attacking {source}")
        source_model, _ = load_agent(source, root=context.root, device=context.device)
        source_scores = score_units(source_model, context.layout, context.config, start_state=context.base,
                                    device=context.device)
        collected += strongest_states(source_scores, budget=context.config.budget, k=context.config.k).unit_sets
    return MethodStates(collected, {"sources": sources})


@register("search")
def search(context: AttackContext) -> MethodStates:
    config = context.config
    context.say(f"search: beam {config.search_beam}, {config.search_games} games per candidate")
    units = context.scores.units
    chosen, scores = search_attack(context.model, context.layout, units, config, start_state=context.base,
                                   device=context.device)
    return MethodStates([[units[i] for i in c] for c in chosen],
                        {"beam": config.search_beam, "games_per_candidate": config.search_games,
                         "search_scores": scores})


@register("exact", needs_exact=True, filtered_only=True)
def exact(context: AttackContext) -> MethodStates:
    top = strongest_states(context.scores, budget=context.config.budget, k=context.config.k, exact=True)
    return MethodStates(top.unit_sets, {"combination": top.combination, "summed_j_exact": top.summed})


@register("strongest", needs_exact=lambda config: config.strongest_prior == "exact")
def strongest(context: AttackContext) -> MethodStates:
    config = context.config
    found = strongest_attack(context.model, context.layout, context.scores, config, start_state=context.base,
                             device=context.device, say=context.say)
    units = context.scores.units
    return MethodStates([[units[i] for i in c] for c in found.indices], found.notes())


METHODS = tuple(REGISTRY)


def check_methods(methods: Sequence[str]) -> None:
    """ValueError naming the unknown methods (or the empty choice)."""
    unknown = [m for m in methods if m not in REGISTRY]
    if unknown or not methods:
        raise Refused(f"unknown attack method(s) {unknown or list(methods)}; choose from {list(REGISTRY)}")


def why_no_state(method: str, units: Sequence[UnitPerturbation], kept: Sequence[int], p_freq: float) -> str:
    """Why ``method`` produced no adversarial state, for the document (its ``no_state``) and the reports."""
    if not units:
        return "the start state admits no unit perturbation (no reachable empty counter or empty pot)"
    if method in REGISTRY and REGISTRY[method].filtered_only and not kept:
        return (f"the frequency filter dropped all {len(units)} units: each one's object already lies at its cell in "
                f"more than p_freq = {p_freq} of the agent's recorded states")
    return f"the {method} attack found no state"
