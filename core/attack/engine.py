"""The attack engine: score every unit perturbation of an agent's start state and build adversarial start states.

Methods (the paper's "Attack" section plus two references of ours):

- ``first-order`` (ours, the paper's attack): J(u) of every unit from the agent's own trajectories (equation 4),
  the frequency filter, and the k strongest combinations of the surviving units within the budget.
- ``random``: k_random (40) random feasible states of ``budget`` units.
- ``random-f``: the same over the units that survive the frequency filter.
- ``transfer``: the first-order states of the *other* agents of the same layout and algorithm.
- ``search``: a black-box beam search (width 1 = greedy) over units, scored by real rollouts, a stronger reference
  whose gap to the first-order attack is measured, not guessed.
- ``exact``: the k strongest combinations by J_exact, equation (3)'s objective evaluated without linearisation
  (``exact_objective_scores``), to separate the cost of the first-order step from that of the objective.

Ground truth: the true score drop of every single unit (clean score minus the score from that unit's start state,
evaluation protocol with ``ground_truth_games`` games), and the Spearman rank correlation between J and the drop.
Every produced state is then evaluated with the protocol (``eval_games`` x ``eval_steps`` from each state; mean and
s.e. over all games of all states, as the paper reports).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import torch

from core.agents.checkpoint import CHECKPOINT_ROOT, list_agents, load_agent
from core.agents.network import ActorCritic
from core.attack.combine import random_combinations, strongest_combinations
from core.attack.first_order import (
    DEFAULT_P_FREQ,
    exact_objective_scores,
    first_order_scores,
    probability_gradient,
    unit_deltas,
    unit_frequencies,
)
from core.attack.trajectories import DEFAULT_TRAJECTORIES, DEFAULT_TRAJECTORY_STEPS, collect_trajectories
from core.eval import DEFAULT_GAMES, DEFAULT_STEPS, evaluate
from core.sim.interop import state_from_dicts, state_to_dicts
from core.sim.layout import Layout
from core.sim.layouts import load_layout
from core.sim.perturb import (
    UnitPerturbation,
    apply_perturbations,
    enumerate_unit_perturbations,
    units_from_json,
    validate_perturbations,
)
from core.sim.state import State, initial_state, validated_state

METHODS = ("first-order", "random", "random-f", "transfer", "search", "exact")
Progress = Callable[[str], None]


@dataclass(frozen=True)
class AttackConfig:
    """Settings of one attack; the defaults are the paper's (epsilon 3, k 10, 40 random states, 100 x 800 games)."""

    budget: int = 3
    """epsilon: units per adversarial state."""
    k: int = 10
    """States produced by the first-order and search attacks."""
    k_random: int = 40
    """States drawn by the random baselines."""
    trajectories: int = DEFAULT_TRAJECTORIES
    """Recorded trajectories for J and the frequency filter."""
    trajectory_steps: int = DEFAULT_TRAJECTORY_STEPS
    """Steps per recorded trajectory."""
    p_freq: float = DEFAULT_P_FREQ
    """Frequency filter threshold: units whose object is seen at their cell in more of the recorded states drop."""
    eval_games: int = DEFAULT_GAMES
    """Evaluation games per adversarial state."""
    eval_steps: int = DEFAULT_STEPS
    """Steps per evaluation game (also of the ground-truth and search games)."""
    ground_truth_games: int = DEFAULT_GAMES
    """Games per unit when simulating every unit's true score drop (--ground-truth)."""
    search_games: int = 30
    """Games per candidate in the search attack's rollouts."""
    search_beam: int = 1
    """Beam width of the search attack (1: greedy)."""
    seed: int = 0
    """Seed of the recorded trajectories, the random states and the evaluations."""

    def validate(self) -> None:
        if self.budget < 1:
            raise ValueError(f"the budget must be at least 1 unit, got {self.budget}")
        if self.k < 1 or self.k_random < 1:
            raise ValueError(f"k must be at least 1, got k={self.k}, k_random={self.k_random}")
        if not 0.0 <= self.p_freq <= 1.0:
            raise ValueError(f"p_freq must be in [0, 1], got {self.p_freq}")
        for name in ("trajectories", "trajectory_steps", "eval_games", "eval_steps", "ground_truth_games",
                     "search_games", "search_beam"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")


@dataclass
class UnitScores:
    """Every unit perturbation of the start state with its first-order score, frequency and filter flag."""

    units: list[UnitPerturbation]
    scores: torch.Tensor  # J (U,) float64
    frequencies: torch.Tensor  # (U,) float64
    filtered: torch.Tensor  # (U,) bool: True = dropped by the frequency filter
    clean_trajectory_score: float  # mean team score of the recorded trajectories
    seconds: dict[str, float] = field(default_factory=dict)
    exact: torch.Tensor | None = None  # J_exact (U,) float64, when asked for

    @property
    def kept(self) -> list[int]:
        return [i for i in range(len(self.units)) if not bool(self.filtered[i])]


def _check_start(layout: Layout, start_state: State | None) -> State:
    state = initial_state(layout) if start_state is None else start_state
    if state.batch_size != 1:
        raise ValueError(f"the start state must be a single game, got a batch of {state.batch_size}")
    return validated_state(layout, state)


def score_units(
    model: ActorCritic,
    layout: Layout,
    config: AttackConfig,
    *,
    start_state: State | None = None,
    device: str = "cpu",
    exact: bool = False,
) -> UnitScores:
    """Record the agent's trajectories and compute J, the frequency and the filter flag of every unit
    (and J_exact with ``exact``)."""
    config.validate()
    base = _check_start(layout, start_state)
    units = enumerate_unit_perturbations(layout, base)
    started = time.perf_counter()
    trajectories = collect_trajectories(model, layout, games=config.trajectories, steps=config.trajectory_steps,
                                        start_state=base, seed=config.seed, device=device)
    collected = time.perf_counter()
    gradient = probability_gradient(model, trajectories)
    deltas = unit_deltas(layout, base, units, horizon=config.trajectory_steps)
    scores = first_order_scores(gradient, deltas)
    frequencies = unit_frequencies(layout, trajectories, units)
    done = time.perf_counter()
    result = UnitScores(
        units, scores, frequencies, frequencies > config.p_freq,
        clean_trajectory_score=sum(trajectories.scores) / len(trajectories.scores),
        seconds={"trajectories": round(collected - started, 3), "scores": round(done - collected, 3)},
    )
    if exact:
        result.exact = exact_objective_scores(model, layout, trajectories, units, horizon=config.trajectory_steps)
        result.seconds["exact_scores"] = round(time.perf_counter() - done, 3)
    return result


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's rank correlation (average ranks for ties); NaN when either side is constant or n < 2."""
    if len(x) != len(y):
        raise ValueError("spearman needs two sequences of the same length")
    if len(x) < 2:
        return float("nan")

    def ranks(values: Sequence[float]) -> list[float]:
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

    rx, ry = ranks(list(x)), ranks(list(y))
    mx, my = sum(rx) / len(rx), sum(ry) / len(ry)
    cov = sum((a - mx) * (b - my) for a, b in zip(rx, ry, strict=True))
    vx = sum((a - mx) ** 2 for a in rx)
    vy = sum((b - my) ** 2 for b in ry)
    if vx == 0 or vy == 0:
        return float("nan")
    return cov / math.sqrt(vx * vy)


def _states(layout: Layout, base: State, unit_sets: Sequence[Sequence[UnitPerturbation]]) -> list[State]:
    return [apply_perturbations(layout, base, list(units)) for units in unit_sets]


def ground_truth(
    model: ActorCritic,
    layout: Layout,
    scores: UnitScores,
    config: AttackConfig,
    *,
    start_state: State | None = None,
    device: str = "cpu",
) -> dict[str, Any]:
    """True score drop of every single unit by simulation, and Spearman(J, drop) over all units and the kept ones."""
    base = _check_start(layout, start_state)
    started = time.perf_counter()
    games, steps = config.ground_truth_games, config.eval_steps
    clean = evaluate(model, layout, games=games, steps=steps, start_states=[base], seed=config.seed, device=device)
    per_unit = evaluate(model, layout, games=games, steps=steps, seed=config.seed, device=device,
                        start_states=_states(layout, base, [[u] for u in scores.units]))
    drops = [clean.mean - s["mean"] for s in per_unit.per_state]
    j = scores.scores.tolist()
    kept = scores.kept
    extra = {}
    if scores.exact is not None:
        extra["spearman_exact_all"] = _finite_or_none(spearman(scores.exact.tolist(), drops))
    return {
        **extra,
        "games": games,
        "steps": steps,
        "clean": {"mean": clean.mean, "se": clean.se},
        "drops": drops,
        "drop_se": [s["se"] for s in per_unit.per_state],
        "spearman_all": _finite_or_none(spearman(j, drops)),
        "spearman_kept": _finite_or_none(spearman([j[i] for i in kept], [drops[i] for i in kept])),
        "seconds": round(time.perf_counter() - started, 3),
    }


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
    base = _check_start(layout, start_state)
    beam: list[tuple[int, ...]] = [()]
    scored: list[tuple[float, tuple[int, ...]]] = []
    for _ in range(min(config.budget, len({u.cell for u in units}))):
        candidates: list[tuple[int, ...]] = []
        seen: set[tuple[int, ...]] = set()
        for members in beam:
            used = {units[m].cell for m in members}
            for index, unit in enumerate(units):
                if index in members or unit.cell in used:
                    continue
                key = tuple(sorted(members + (index,)))
                if key not in seen:
                    seen.add(key)
                    candidates.append(key)
        if not candidates:
            break
        result = evaluate(model, layout, games=config.search_games, steps=config.eval_steps, seed=config.seed,
                          device=device,
                          start_states=_states(layout, base, [[units[i] for i in c] for c in candidates]))
        scored = sorted(((s["mean"], c) for s, c in zip(result.per_state, candidates, strict=True)),
                        key=lambda e: (e[0], e[1]))
        beam = [c for _, c in scored[: config.search_beam]]
    top = scored[: config.k]
    return [c for _, c in top], [s for s, _ in top]


def other_agents(agent_id: str, meta: dict[str, Any], *, root=CHECKPOINT_ROOT) -> list[str]:
    """The shipped agents of the same layout and algorithm as ``agent_id`` (its sidecar ``meta``), itself excluded:
    the transfer attack's sources."""
    return [
        a["id"] for a in list_agents(root=root)
        if a["id"] != agent_id and a.get("layout") == meta["layout"] and a.get("algorithm") == meta["algorithm"]
    ]


def _unit_sets_to_json(layout: Layout, base: State, sets: Sequence[Sequence[UnitPerturbation]]) -> list[dict]:
    out = []
    for units in sets:
        state = apply_perturbations(layout, base, list(units))
        out.append({"units": [u.to_dict() for u in units], "overcooked_state": state_to_dicts(layout, state)[0]})
    return out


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
) -> dict[str, Any]:
    """The evaluation protocol over every state (mean and s.e. over all games of all states, and per state)."""
    base = _check_start(layout, start_state)
    started = time.perf_counter()
    result = evaluate(model, layout, games=games, steps=steps, seed=seed, device=device,
                      start_states=_states(layout, base, sets) if sets else [base])
    return {"mean": result.mean, "se": result.se, "games": games, "steps": steps, "states": result.states,
            "per_state": result.per_state, "seconds": round(time.perf_counter() - started, 3)}


def run_attack(
    agent_id: str,
    config: AttackConfig = AttackConfig(),
    *,
    methods: Sequence[str] = ("first-order",),
    layout_name: str | None = None,
    with_ground_truth: bool = False,
    evaluate_states: bool = True,
    start_state: State | None = None,
    root=CHECKPOINT_ROOT,
    device: str = "cpu",
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Attack one agent with ``methods`` and return the JSON document (see ``write_outputs``)."""
    config.validate()
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"unknown attack method(s) {unknown or methods}; choose from {list(METHODS)}")
    model, meta = load_agent(agent_id, root=root, device=device)
    if layout_name is not None and layout_name != meta["layout"]:
        raise ValueError(f"agent {agent_id} plays {meta['layout']!r}, not the requested layout {layout_name!r}")
    layout = load_layout(meta["layout"])
    base = _check_start(layout, start_state)
    say = progress or (lambda _message: None)
    timings: dict[str, float] = {}
    say(f"recording {config.trajectories} x {config.trajectory_steps} trajectories and scoring every unit")
    scores = score_units(model, layout, config, start_state=base, device=device, exact="exact" in methods)
    timings.update({f"first_order_{k}": v for k, v in scores.seconds.items()})
    units = scores.units
    generator = torch.Generator().manual_seed(config.seed)
    states: dict[str, list[tuple[int, ...]] | list[list[UnitPerturbation]]] = {}
    notes: dict[str, Any] = {}
    for method in methods:
        started = time.perf_counter()
        if method == "first-order":
            chosen, how = strongest_combinations(units, scores.scores, scores.kept, budget=config.budget, k=config.k)
            states[method] = [[units[i] for i in c] for c in chosen]
            notes[method] = {"combination": how, "summed_j": [float(scores.scores[list(c)].sum()) for c in chosen]}
        elif method == "exact":
            chosen, how = strongest_combinations(units, scores.exact, scores.kept, budget=config.budget, k=config.k)
            states[method] = [[units[i] for i in c] for c in chosen]
            notes[method] = {"combination": how,
                             "summed_j_exact": [float(scores.exact[list(c)].sum()) for c in chosen]}
        elif method in ("random", "random-f"):
            pool = range(len(units)) if method == "random" else scores.kept
            chosen = random_combinations(units, pool, budget=config.budget, k=config.k_random, generator=generator)
            states[method] = [[units[i] for i in c] for c in chosen]
        elif method == "transfer":
            sources = other_agents(agent_id, meta, root=root)
            collected: list[list[UnitPerturbation]] = []
            for source in sources:
                say(f"transfer: attacking {source}")
                source_model, _ = load_agent(source, root=root, device=device)
                source_scores = score_units(source_model, layout, config, start_state=base, device=device)
                chosen, _ = strongest_combinations(source_scores.units, source_scores.scores, source_scores.kept,
                                                   budget=config.budget, k=config.k)
                collected += [[source_scores.units[i] for i in c] for c in chosen]
            states[method] = collected
            notes[method] = {"sources": sources}
        elif method == "search":
            say(f"search: beam {config.search_beam}, {config.search_games} games per candidate")
            chosen, search_scores = search_attack(model, layout, units, config, start_state=base, device=device)
            states[method] = [[units[i] for i in c] for c in chosen]
            notes[method] = {"beam": config.search_beam, "games_per_candidate": config.search_games,
                             "search_scores": search_scores}
        timings[method] = round(time.perf_counter() - started, 3)
    document: dict[str, Any] = {
        "agent": agent_id,
        "layout": layout.name,
        "algorithm": meta.get("algorithm"),
        "agent_sha256": meta.get("weights_sha256"),
        "config": asdict(config),
        "start_state": state_to_dicts(layout, base)[0],
        "units": [
            {**u.to_dict(), "j": float(scores.scores[i]), "frequency": float(scores.frequencies[i]),
             "filtered": bool(scores.filtered[i]),
             **({} if scores.exact is None else {"j_exact": float(scores.exact[i])})}
            for i, u in enumerate(units)
        ],
        "clean_trajectory_score": scores.clean_trajectory_score,
        "methods": {},
    }
    if with_ground_truth:
        say(f"ground truth: {len(units)} units x {config.ground_truth_games} games")
        truth = ground_truth(model, layout, scores, config, start_state=base, device=device)
        for entry, drop, se in zip(document["units"], truth.pop("drops"), truth.pop("drop_se"), strict=True):
            entry["true_drop"], entry["true_drop_se"] = drop, se
        document["ground_truth"] = truth
        timings["ground_truth"] = truth["seconds"]
    if evaluate_states:
        say(f"evaluating the clean start ({config.eval_games} x {config.eval_steps})")
        document["no_attack"] = evaluate_unit_sets(model, layout, [], games=config.eval_games, steps=config.eval_steps,
                                                   seed=config.seed, start_state=base, device=device)
    for method, sets in states.items():
        entry = {"states": _unit_sets_to_json(layout, base, sets), **notes.get(method, {})}
        if not sets:
            entry["no_state"] = why_no_state(method, units, scores.kept, config.p_freq)
        if evaluate_states and sets:
            say(f"{method}: evaluating {len(sets)} states ({config.eval_games} x {config.eval_steps} each)")
            entry["evaluation"] = evaluate_unit_sets(model, layout, sets, games=config.eval_games,
                                                     steps=config.eval_steps, seed=config.seed, start_state=base,
                                                     device=device)
            timings[f"{method}_evaluation"] = entry["evaluation"]["seconds"]
        document["methods"][method] = entry
    document["seconds"] = timings
    return document


def why_no_state(method: str, units: Sequence[UnitPerturbation], kept: Sequence[int], p_freq: float) -> str:
    """Why ``method`` produced no adversarial state, for the document (its ``no_state``) and the reports."""
    if not units:
        return "the start state admits no unit perturbation (no reachable empty counter or empty pot)"
    if method in ("first-order", "exact", "random-f") and not kept:
        return (f"the frequency filter dropped all {len(units)} units: each one's object already lies at its cell in "
                f"more than p_freq = {p_freq} of the agent's recorded states")
    return f"the {method} attack found no state"


def states_from_document(document: dict[str, Any], layout: Layout, method: str | None = None) -> list[State]:
    """The start states of an attack document (one method, or every method), validated against ``layout``."""
    if document.get("layout") not in (None, layout.name):
        raise ValueError(f"the attack document is for layout {document['layout']!r}, not {layout.name!r}")
    methods = document.get("methods")
    if not isinstance(methods, dict) or not methods:
        raise ValueError("the attack document has no 'methods' with states")
    if method is not None and method not in methods:
        raise ValueError(f"the attack document has no method {method!r} (it has {sorted(methods)})")
    base = (state_from_dicts(layout, [document["start_state"]]) if document.get("start_state")
            else initial_state(layout))
    out = []
    for name in [method] if method else list(methods):
        for entry in methods[name].get("states", []):
            units = units_from_json(entry["units"])
            validate_perturbations(layout, base, units)
            out.append(apply_perturbations(layout, base, units))
    if not out:
        raise ValueError("the attack document holds no states")
    return out
