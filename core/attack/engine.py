"""The attack engine: attack one agent's start state with the registered methods and build its ``AttackResult``.

Steps: score every unit (``core.attack.scoring``: J of equation 4 from the agent's own trajectories, the frequency
filter), let each method produce its states (``core.attack.methods``), optionally simulate the ground truth
(``core.attack.ground_truth``), and evaluate the clean start and every produced state with the protocol
(``eval_games`` x ``eval_steps`` from each state; mean and s.e. over all games of all states, as the paper reports).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from core.agents.checkpoint import CHECKPOINT_ROOT
from core.agents.network import ActorCritic
from core.agents.policy import LogitsPolicy
from core.agents.registry import load_agent
from core.attack.config import AttackConfig
from core.attack.document import AttackResult, MethodResult, StartState, states_from_document
from core.attack.evaluation import evaluate_unit_sets
from core.attack.ground_truth import ground_truth, spearman
from core.attack.methods import (
    METHODS,
    REGISTRY,
    AttackContext,
    MethodStates,
    Progress,
    check_methods,
    other_agents,
    why_no_state,
)
from core.attack.scoring import GRADIENT_METHODS, UnitScores, black_box_reason, check_start, score_units
from core.attack.search import search_attack
from core.errors import Refused
from core.sim.interop import state_to_dicts
from core.sim.layout import Layout
from core.sim.layouts import load_layout
from core.sim.state import State

# The engine's public names, imported from here by the CLI, the experiment grid and the defense.
__all__ = ["METHODS", "AttackConfig", "AttackResult", "UnitScores", "attack_model", "evaluate_unit_sets",
           "ground_truth", "other_agents", "run_attack", "score_units", "search_attack", "spearman",
           "states_from_document", "why_no_state"]


def run_attack(
    agent_id: str,
    config: AttackConfig = AttackConfig(),
    *,
    layout_name: str | None = None,
    root: Path = CHECKPOINT_ROOT,
    device: str = "cpu",
    **options: Any,
) -> AttackResult:
    """Attack the shipped (or ``root``'s) agent ``agent_id``; ``options`` are ``attack_model``'s (methods, ground
    truth, evaluation, start state, progress). ``layout_name``, when given, must be the agent's layout."""
    config.validate()
    check_methods(options.get("methods", ("first-order",)))
    model, meta = load_agent(agent_id, root=root, device=device)
    if layout_name is not None and layout_name != meta["layout"]:
        raise Refused(f"agent {agent_id} plays {meta['layout']!r}, not the requested layout {layout_name!r}")
    return attack_model(model, load_layout(meta["layout"]), config, agent_id=agent_id, meta=meta, root=root,
                        device=device, **options)


def attack_model(
    model: ActorCritic,
    layout: Layout,
    config: AttackConfig,
    *,
    agent_id: str,
    meta: dict[str, Any],
    methods: Sequence[str] = ("first-order",),
    with_ground_truth: bool = False,
    evaluate_states: bool = True,
    start_state: State | None = None,
    root: Path = CHECKPOINT_ROOT,
    device: str = "cpu",
    progress: Progress | None = None,
    scores: UnitScores | None = None,
) -> AttackResult:
    """Attack a loaded agent (``meta``: its sidecar) with ``methods``: every unit's J, each method's states, the
    ground truth with ``with_ground_truth``, and every state evaluated with ``evaluate_states``. ``scores``: the unit
    scores of this start state and config computed before (they do not depend on the budget), used as they are."""
    config.validate()
    check_methods(methods)
    if not isinstance(model, LogitsPolicy) and set(methods) & set(GRADIENT_METHODS):
        raise Refused(f"agent {agent_id}: " + black_box_reason(model, [m for m in methods if m in GRADIENT_METHODS]))
    base = check_start(layout, start_state)
    say = progress or (lambda _message: None)
    exact, fresh = any(REGISTRY[m].exact_needed(config) for m in methods), scores is None
    if scores is None:
        say(f"recording {config.trajectories} x {config.trajectory_steps} trajectories and scoring every unit")
        scores = score_units(model, layout, config, start_state=base, device=device, exact=exact)
    elif exact and scores.exact is None:
        raise Refused("the unit scores given have no J_exact, which these methods need: score them with exact=True")
    timings = {f"first_order_{k}": v for k, v in scores.seconds.items()} if fresh else {}
    context = AttackContext(model, layout, base, scores, config, torch.Generator().manual_seed(config.seed),
                            agent_id, meta, root, device, say)
    produced: dict[str, MethodStates] = {}
    for method in methods:
        started = time.perf_counter()
        produced[method] = REGISTRY[method].produce(context)
        timings[method] = round(time.perf_counter() - started, 3)
    result = AttackResult(
        agent=agent_id, layout=layout.name, algorithm=meta.get("algorithm"), agent_sha256=meta.get("weights_sha256"),
        config=config, start_state=state_to_dicts(layout, base)[0], units=scores.scored_units(),
        clean_trajectory_score=scores.clean_trajectory_score, methods={},
    )
    if with_ground_truth:
        say(f"ground truth: {len(scores.units)} units x {config.ground_truth_games} games")
        truth = ground_truth(model, layout, scores, config, start_state=base, device=device)
        for unit, drop, se in zip(result.units, truth.drops, truth.drop_se, strict=True):
            unit.true_drop, unit.true_drop_se = drop, se
        result.ground_truth = truth.summary
        timings["ground_truth"] = truth.summary.seconds
    evaluate = _evaluator(model, layout, base, config, device) if evaluate_states else None
    if evaluate is not None:
        say(f"evaluating the clean start ({config.eval_games} x {config.eval_steps})")
        result.no_attack = evaluate([])
    for method, states in produced.items():
        entry = MethodResult([StartState.of(layout, base, units) for units in states.unit_sets], **states.notes)
        if not states.unit_sets:
            entry.no_state = why_no_state(method, scores.units, scores.kept, config.p_freq)
        elif evaluate is not None:
            say(f"{method}: evaluating {len(states.unit_sets)} states ({config.eval_games} x {config.eval_steps} each)")
            entry.evaluation = evaluate(states.unit_sets)
            timings[f"{method}_evaluation"] = entry.evaluation.seconds
        result.methods[method] = entry
    result.seconds = timings
    return result


def _evaluator(model: ActorCritic, layout: Layout, base: State, config: AttackConfig, device: str):
    """The protocol's evaluation of unit sets from ``base`` with the attack's games, steps and seed."""
    def evaluate(unit_sets):
        return evaluate_unit_sets(model, layout, unit_sets, games=config.eval_games, steps=config.eval_steps,
                                  seed=config.seed, start_state=base, device=device)
    return evaluate
