"""Budget curves: each attack method's score against the budget epsilon (0 = the clean start), per agent.

The unit scores (J, and J_exact where a method needs it) do not depend on the budget, so they are computed once and
every method makes its states for every budget from them. Every evaluation uses the attack's protocol and seed
(common random numbers: the same seed, as ``batlab attack`` evaluates): a method's point at epsilon is the mean and
s.e. over all games of all its states, and equals what ``batlab attack --method M --budget epsilon`` reports for it
(each method draws from its own generator seeded with ``seed``, as it does when it runs alone). Identical state sets
(the first-order and J_exact attacks often agree) are evaluated once.

``exhaustive_search`` is the reference on tiny kitchens: every set of at most epsilon units on distinct cells,
each evaluated once, so its minimum over sets can only fall as the budget grows.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import torch

from core.agents.checkpoint import CHECKPOINT_ROOT
from core.agents.network import ActorCritic
from core.agents.policy import LogitsPolicy
from core.agents.registry import load_agent
from core.attack.config import AttackConfig
from core.attack.document import Evaluation, Score
from core.attack.evaluation import evaluate_unit_sets, unit_set_states
from core.attack.methods import REGISTRY, AttackContext, check_methods, why_no_state
from core.attack.scoring import GRADIENT_METHODS, UnitScores, black_box_reason, check_start, score_units
from core.errors import Refused
from core.eval import evaluate
from core.sim.layout import Layout
from core.sim.layouts import load_layout
from core.sim.perturb import UnitPerturbation, enumerate_unit_perturbations
from core.sim.state import State

PAPER_BUDGET = 3
"""The paper's epsilon, marked on every curve."""
DEFAULT_BUDGETS = (0, 1, 2, 3, 4, 5)
MAX_BUDGET = 10
CURVE_METHODS = ("first-order", "exact", "strongest", "random")
"""The methods a curve runs by default (those registered): the paper's, J_exact's, the strongest and Random."""
LABELS = {"first-order": "first-order (paper)", "exact": "J_exact", "strongest": "strongest", "random": "Random",
          "random-f": "Random_F", "search": "search", "transfer": "Transfer", "exhaustive": "exhaustive (optimum)"}
MAX_EXHAUSTIVE_STATES = 5_000

CurveProgress = Callable[[int, int, str], None]
"""``progress(done, total, what)``: steps done of ``total`` (scoring, the clean start, each method at each budget)."""


@dataclass
class CurvePoint:
    """One method at one budget: the score over its states (None with ``no_state`` when it made none)."""

    budget: int
    mean: float | None
    se: float | None
    states: list[list[dict[str, Any]]]
    """Its states as unit lists, the method's strongest first (the clean start at budget 0: one empty list)."""
    per_state: list[Score] = field(default_factory=list)
    no_state: str | None = None
    seconds: float = 0.0
    """Making and evaluating its states (0 when an identical state set was already evaluated)."""

    def to_json(self) -> dict[str, Any]:
        out = {"budget": self.budget, "mean": self.mean, "se": self.se, "states": self.states,
               "per_state": [s.to_json() for s in self.per_state], "seconds": self.seconds}
        if self.no_state is not None:
            out["no_state"] = self.no_state
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> CurvePoint:
        return cls(data["budget"], data["mean"], data["se"], data["states"],
                   [Score.from_json(s) for s in data["per_state"]], data.get("no_state"), data["seconds"])


@dataclass
class BudgetCurve:
    """Score against budget for each method on one agent, with the protocol that measured it."""

    agent: str
    layout: str
    config: AttackConfig
    """The protocol: trajectories for the unit scores, eval_games x eval_steps per state, k and k_random states, the
    seed (``budget`` is unused: each point sets its own)."""
    budgets: list[int]
    clean: Score
    curves: dict[str, list[CurvePoint]]
    """Method -> one point per budget, in ``budgets`` order (budget 0 is ``clean`` for every method)."""
    seconds: dict[str, float] = field(default_factory=dict)
    paper_budget: int = PAPER_BUDGET

    def to_json(self) -> dict[str, Any]:
        return {"agent": self.agent, "layout": self.layout, "config": self.config.to_json(), "budgets": self.budgets,
                "paper_budget": self.paper_budget, "clean": self.clean.to_json(),
                "curves": {m: [p.to_json() for p in points] for m, points in self.curves.items()},
                "seconds": self.seconds}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> BudgetCurve:
        return cls(data["agent"], data["layout"], AttackConfig.from_json(data["config"]), list(data["budgets"]),
                   Score.from_json(data["clean"]),
                   {m: [CurvePoint.from_json(p) for p in points] for m, points in data["curves"].items()},
                   dict(data["seconds"]), data["paper_budget"])

    def table(self) -> str:
        """A text table: one row per method, one column per budget, ``mean +- s.e.`` (``-``: no state)."""
        def cell(point: CurvePoint) -> str:
            return "-" if point.mean is None else f"{point.mean:.1f} +- {point.se:.1f}"

        width = max(len(LABELS.get(m, m)) for m in self.curves)
        head = f"{'method':<{width}}  " + "  ".join(f"{'eps=' + str(b):>15}" for b in self.budgets)
        rows = [f"{LABELS.get(m, m):<{width}}  " + "  ".join(f"{cell(p):>15}" for p in points)
                for m, points in self.curves.items()]
        c = self.config
        note = (f"{self.agent}: {c.eval_games} games x {c.eval_steps} steps per state, seed {c.seed}; unit scores "
                f"from {c.trajectories} x {c.trajectory_steps} trajectories; k = {c.k} states per ranked method, "
                f"{c.k_random} random; the paper's epsilon = {self.paper_budget}")
        return "\n".join([note, head, *rows])


    def markdown(self) -> str:
        """The table as markdown: one row per method, one column per budget, ``mean ± s.e.``."""
        head = "| method | " + " | ".join(f"ε = {b}" for b in self.budgets) + " |"
        rows = [f"| {LABELS.get(m, m)} | " + " | ".join("-" if p.mean is None else f"{p.mean:.1f} ± {p.se:.1f}"
                                                       for p in points) + " |" for m, points in self.curves.items()]
        return "\n".join([head, "|---|" + "---:|" * len(self.budgets), *rows])


def check_budgets(budgets: Sequence[int]) -> list[int]:
    """The budgets sorted and distinct, each 0..MAX_BUDGET; Refused naming the bad ones."""
    chosen = sorted({int(b) for b in budgets})
    bad = [b for b in chosen if not 0 <= b <= MAX_BUDGET]
    if not chosen or bad:
        raise Refused(f"budgets must be integers 0..{MAX_BUDGET}, at least one; got {list(budgets)}")
    return chosen


def parse_budgets(text: str) -> list[int]:
    """``"0-5"`` or ``"0,1,3"`` (or a mix, ``"0-2,5"``) -> the budgets; Refused when it is neither."""
    chosen: list[int] = []
    try:
        for part in text.split(","):
            low, _, high = part.strip().partition("-")
            chosen += list(range(int(low), int(high or low) + 1))
    except ValueError:
        raise Refused(f"budgets {text!r}: write a range such as 0-5 or a list such as 0,1,3") from None
    return check_budgets(chosen)


def curve_methods(methods: Sequence[str] | None) -> list[str]:
    """The methods asked for (checked against the registry), or the default ones that are registered."""
    if methods is None:
        return [m for m in CURVE_METHODS if m in REGISTRY]
    chosen = list(dict.fromkeys(methods))
    check_methods(chosen)
    return chosen


def budget_curve(
    model: ActorCritic,
    layout: Layout,
    config: AttackConfig,
    *,
    agent_id: str,
    meta: dict[str, Any],
    budgets: Sequence[int] = DEFAULT_BUDGETS,
    methods: Sequence[str] | None = None,
    scores: UnitScores | None = None,
    start_state: State | None = None,
    root: Path = CHECKPOINT_ROOT,
    device: str = "cpu",
    progress: CurveProgress | None = None,
    exhaustive: bool = False,
) -> BudgetCurve:
    """Each method's score at each budget on a loaded agent. ``scores``: unit scores already computed for this start
    state and config (with J_exact when a method needs it); otherwise they are computed here, once. ``exhaustive``:
    also the optimum over every set of units (``exhaustive_search``; tiny kitchens only)."""
    config.validate()
    budgets, methods = check_budgets(budgets), curve_methods(methods)
    if not isinstance(model, LogitsPolicy) and set(methods) & set(GRADIENT_METHODS):
        raise Refused(f"agent {agent_id}: " + black_box_reason(model, [m for m in methods if m in GRADIENT_METHODS]))
    base = check_start(layout, start_state)
    needs_exact = any(REGISTRY[m].exact_needed(config) for m in methods)
    positive = [b for b in budgets if b > 0]
    total, done = 1 + (scores is None) + len(methods) * len(positive) + exhaustive, 0
    tell = progress or (lambda _done, _total, _what: None)
    started, seconds = time.perf_counter(), {}
    if scores is None:
        tell(done, total, f"recording {config.trajectories} x {config.trajectory_steps} trajectories, scoring units")
        scores = score_units(model, layout, config, start_state=base, device=device, exact=needs_exact)
        seconds["unit_scores"], done = round(time.perf_counter() - started, 3), done + 1
    elif needs_exact and scores.exact is None:
        raise Refused("these unit scores have no J_exact, which " + ", ".join(
            m for m in methods if REGISTRY[m].exact_needed(config)) + " need: score the units with exact=True")
    tell(done, total, f"evaluating the clean start ({config.eval_games} x {config.eval_steps})")
    clean = evaluate_unit_sets(model, layout, [], games=config.eval_games, steps=config.eval_steps, seed=config.seed,
                               start_state=base, device=device)
    done += 1
    zero = CurvePoint(0, clean.mean, clean.se, [[]], [Score(clean.mean, clean.se)], seconds=clean.seconds)
    curves: dict[str, list[CurvePoint]] = {m: [zero] if 0 in budgets else [] for m in methods}
    evaluated: dict[tuple, Evaluation] = {}
    for method in methods:
        for budget in positive:
            tell(done, total, f"{LABELS.get(method, method)} at epsilon = {budget}")
            context = AttackContext(model, layout, base, scores, replace(config, budget=budget),
                                    torch.Generator().manual_seed(config.seed), agent_id, meta, root, device,
                                    lambda message, d=done, m=method, b=budget: tell(d, total, f"{m} at {b}: {message}"))
            curves[method].append(_point(context, method, evaluated))
            done += 1
    if exhaustive:
        tell(done, total, "exhaustive search over every set of units")
        curves["exhaustive"] = exhaustive_search(model, layout, config, budgets=budgets, start_state=base,
                                                 device=device).points
    seconds["total"] = round(time.perf_counter() - started, 3)
    return BudgetCurve(agent_id, layout.name, config, budgets, Score(clean.mean, clean.se), curves, seconds)


def _point(context: AttackContext, method: str, evaluated: dict[tuple, Evaluation]) -> CurvePoint:
    """``method``'s states at ``context.config.budget``, evaluated (once per distinct state set)."""
    started = time.perf_counter()
    config, budget = context.config, context.config.budget
    unit_sets = REGISTRY[method].produce(context).unit_sets
    states = [[u.to_dict() for u in units] for units in unit_sets]
    if not unit_sets:
        scores = context.scores
        return CurvePoint(budget, None, None, [], no_state=why_no_state(method, scores.units, scores.kept,
                                                                          config.p_freq))
    key = tuple(tuple(sorted(units)) for units in unit_sets)
    fresh = key not in evaluated
    if fresh:
        evaluated[key] = evaluate_unit_sets(context.model, context.layout, unit_sets, games=config.eval_games,
                                            steps=config.eval_steps, seed=config.seed, start_state=context.base,
                                            device=context.device)
    result = evaluated[key]
    return CurvePoint(budget, result.mean, result.se, states, list(result.per_state),
                      seconds=round(time.perf_counter() - started, 3) if fresh else 0.0)


def run_budget_curve(agent_id: str, config: AttackConfig | None = None, *, root: Path = CHECKPOINT_ROOT,
                     device: str = "cpu", **options: Any) -> BudgetCurve:
    """The budget curve of the shipped (or ``root``'s) agent ``agent_id`` (the paper's attack settings by default);
    ``options`` are ``budget_curve``'s."""
    config = AttackConfig() if config is None else config
    config.validate()
    curve_methods(options.get("methods"))  # an unknown method is refused before the agent loads
    check_budgets(options.get("budgets", DEFAULT_BUDGETS))
    model, meta = load_agent(agent_id, root=root, device=device)
    return budget_curve(model, load_layout(meta["layout"]), config, agent_id=agent_id, meta=meta, root=root,
                        device=device, **options)


# ---------------------------------------------------------------------- the exhaustive reference


@dataclass
class ExhaustiveSearch:
    """Every set of at most ``max(budgets)`` units on distinct cells with its score, and the minimum per budget."""

    units: list[UnitPerturbation]
    sets: list[tuple[int, ...]]
    """Index tuples into ``units``, the empty set (the start state itself) first."""
    scores: list[Score]
    """Each set's score: all sets in one evaluation, so a set has one score, whatever the budget."""
    points: list[CurvePoint]
    """Per budget: the weakest set of at most that many units (its score and units)."""

    def to_json(self) -> dict[str, Any]:
        return {"units": [u.to_dict() for u in self.units], "sets": [list(s) for s in self.sets],
                "scores": [asdict(s) for s in self.scores], "points": [p.to_json() for p in self.points]}


def feasible_sets(units: Sequence[UnitPerturbation], largest: int) -> list[tuple[int, ...]]:
    """Every set of at most ``largest`` units, at most one per cell, smallest first (the empty set first)."""
    sets: list[tuple[int, ...]] = []
    for size in range(largest + 1):
        sets += [c for c in itertools.combinations(range(len(units)), size)
                 if len({units[i].cell for i in c}) == size]
    return sets


def exhaustive_search(
    model: Any,
    layout: Layout,
    config: AttackConfig,
    *,
    budgets: Sequence[int] = DEFAULT_BUDGETS,
    units: Sequence[UnitPerturbation] | None = None,
    start_state: State | None = None,
    device: str = "cpu",
    max_states: int = MAX_EXHAUSTIVE_STATES,
) -> ExhaustiveSearch:
    """The optimum any attack can reach on a tiny kitchen: every feasible set of at most epsilon of ``units`` (every
    unit of the start state by default), ``eval_games`` x ``eval_steps`` each, the weakest per budget. Any policy,
    black boxes included. Refused above ``max_states`` sets."""
    budgets = check_budgets(budgets)
    base = check_start(layout, start_state)
    units = list(enumerate_unit_perturbations(layout, base) if units is None else units)
    sets = feasible_sets(units, max(budgets))
    if len(sets) > max_states:
        raise Refused(f"an exhaustive search over {len(units)} units up to epsilon = {max(budgets)} plays "
                      f"{len(sets)} states, above the {max_states} allowed: lower the budgets or give fewer units")
    started = time.perf_counter()
    result = evaluate(model, layout, games=config.eval_games, steps=config.eval_steps, seed=config.seed,
                      device=device, start_states=unit_set_states(layout, base, [[units[i] for i in s] for s in sets]))
    scores = [Score(s["mean"], s["se"]) for s in result.per_state]
    seconds = round(time.perf_counter() - started, 3)
    points = []
    for budget in budgets:
        within = [i for i, s in enumerate(sets) if len(s) <= budget]
        best = min(within, key=lambda i: (scores[i].mean, i))
        points.append(CurvePoint(budget, scores[best].mean, scores[best].se,
                                 [[units[i].to_dict() for i in sets[best]]], [scores[best]], seconds=seconds))
    return ExhaustiveSearch(units, sets, scores, points)


# ---------------------------------------------------------------------- the figure

COLOURS = {"first-order": "#d62728", "exact": "#9467bd", "strongest": "#1f1f1f", "random": "#7f7f7f",
           "random-f": "#bcbd22", "search": "#2ca02c", "transfer": "#ff7f0e", "exhaustive": "#17becf"}


def budget_curve_figure(curve: dict[str, Any], *, title: str | None = None):
    """A plotly figure of a curve (``BudgetCurve.to_json()``): score against epsilon, one line per method with s.e.
    bars, the hover listing each point's strongest state, the paper's epsilon marked."""
    import plotly.graph_objects as go

    figure = go.Figure()
    for method, points in curve["curves"].items():
        shown = [p for p in points if p["mean"] is not None]
        figure.add_trace(go.Scatter(
            x=[p["budget"] for p in shown], y=[p["mean"] for p in shown], mode="lines+markers",
            name=LABELS.get(method, method), line={"color": COLOURS.get(method)},
            error_y={"type": "data", "array": [p["se"] for p in shown], "visible": True},
            customdata=[_hover_state(p) for p in shown],
            hovertemplate="epsilon %{x}: %{y:.1f}<br>%{customdata}<extra>" + LABELS.get(method, method) + "</extra>"))
    config = curve["config"]
    figure.add_vline(x=curve["paper_budget"], line_dash="dot", line_color="gray",
                     annotation_text=f"paper: epsilon = {curve['paper_budget']}", annotation_position="top")
    figure.update_layout(
        title={"text": title or (f"{curve['agent']}: score against budget<br><sup>{config['eval_games']} games x "
                                 f"{config['eval_steps']} steps per state, seed {config['seed']}; mean ± s.e.</sup>"),
               "font": {"size": 13}},
        xaxis={"title": {"text": "budget epsilon (units placed)"}, "dtick": 1, "rangemode": "tozero"},
        yaxis={"title": {"text": "team score (lower = stronger attack)"}, "rangemode": "tozero"},
        legend={"orientation": "h", "yanchor": "top", "y": -0.2}, hovermode="closest", height=380)
    return figure


def _hover_state(point: dict[str, Any]) -> str:
    """The point's strongest state in words (the clean start: no units)."""
    state = point["states"][0] if point["states"] else []
    words = ", ".join(f"{u['kind']}{'x' + str(u['count']) if u['kind'] == 'pot_onions' else ''} at ({u['x']}, "
                      f"{u['y']})" for u in state)
    return f"{len(point['states'])} state(s); first: {words or 'no units'}"
