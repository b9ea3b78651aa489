"""The attack document, typed: ``AttackResult`` and its parts, each with ``to_json`` / ``from_json``.

An attack document is what ``run_attack`` returns and ``batlab attack`` writes as ``attack.json``: the attacked agent,
the settings, every unit perturbation with its first-order score J, frequency and filter flag (and, when computed,
J_exact and the true score drop), each method's start states with their evaluation, the ground truth and the clean
score. Version 2 writes ``"version": 2``; version 1 (the documents committed under ``docs/results/``) has no version
field and the same content, so both are read by one ``from_json``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from core.attack.config import AttackConfig
from core.errors import Refused
from core.sim.interop import state_from_dicts, state_to_dicts
from core.sim.layout import Layout
from core.sim.perturb import UnitPerturbation, apply_perturbations, units_from_json, validate_perturbations
from core.sim.state import State, initial_state

DOCUMENT_VERSION = 2
READABLE_VERSIONS = (1, 2)


def _object(data: Any, what: str, required: Sequence[str], optional: Sequence[str] = ()) -> Mapping[str, Any]:
    """``data`` as a mapping with every ``required`` key and nothing beyond ``optional``; ValueError otherwise."""
    if not isinstance(data, Mapping):
        raise Refused(f"{what} must be an object, got {type(data).__name__}")
    missing = [k for k in required if k not in data]
    if missing:
        raise Refused(f"{what} has no {', '.join(repr(k) for k in missing)}")
    unknown = set(data) - set(required) - set(optional)
    if unknown:
        raise Refused(f"{what} has unknown keys {sorted(unknown)}")
    return data


def _list(data: Any, what: str) -> list:
    if not isinstance(data, list):
        raise Refused(f"{what} must be a list, got {type(data).__name__}")
    return data


@dataclass(frozen=True)
class Score:
    """A mean and its standard error."""

    mean: float
    se: float

    def to_json(self) -> dict[str, float]:
        return {"mean": self.mean, "se": self.se}

    @classmethod
    def from_json(cls, data: Any, what: str = "a score") -> Score:
        data = _object(data, what, ("mean", "se"))
        return cls(data["mean"], data["se"])


@dataclass
class Evaluation:
    """The evaluation protocol over a set of start states: mean and s.e. over all games of all states, and per state."""

    mean: float
    se: float
    games: int
    """Games per start state."""
    steps: int
    states: int
    per_state: list[Score]
    seconds: float

    def to_json(self) -> dict[str, Any]:
        return {"mean": self.mean, "se": self.se, "games": self.games, "steps": self.steps, "states": self.states,
                "per_state": [s.to_json() for s in self.per_state], "seconds": self.seconds}

    @classmethod
    def from_json(cls, data: Any, what: str = "an evaluation") -> Evaluation:
        data = _object(data, what, [f.name for f in fields(cls)])
        per_state = [Score.from_json(s, f"{what}'s per_state") for s in _list(data["per_state"], f"{what}'s per_state")]
        return cls(data["mean"], data["se"], data["games"], data["steps"], data["states"], per_state, data["seconds"])


@dataclass
class ScoredUnit:
    """One unit perturbation of the start state with its first-order score J, frequency and filter flag."""

    unit: UnitPerturbation
    j: float | None
    """None for a black-box policy (no logits, no gradient)."""
    frequency: float
    """Fraction of the recorded states in which the unit's object already lies at its cell."""
    filtered: bool
    """Dropped by the frequency filter."""
    j_exact: float | None = None
    """J_exact, when the exact objective was computed."""
    true_drop: float | None = None
    """Clean score minus the score from this unit's start state, when the ground truth was computed."""
    true_drop_se: float | None = None

    def to_json(self) -> dict[str, Any]:
        out = {**self.unit.to_dict(), "j": self.j, "frequency": self.frequency, "filtered": self.filtered}
        for name in ("j_exact", "true_drop", "true_drop_se"):
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        return out

    @classmethod
    def from_json(cls, data: Any) -> ScoredUnit:
        data = _object(data, "a scored unit", ("kind", "x", "y", "j", "frequency", "filtered"),
                       ("count", "j_exact", "true_drop", "true_drop_se"))
        unit = UnitPerturbation.from_dict({k: data[k] for k in ("kind", "x", "y", "count") if k in data})
        return cls(unit, data["j"], data["frequency"], data["filtered"], data.get("j_exact"), data.get("true_drop"),
                   data.get("true_drop_se"))


@dataclass
class StartState:
    """One adversarial start state: its units, and the state in overcooked_ai's ``OvercookedState.to_dict()`` form."""

    units: list[UnitPerturbation]
    overcooked_state: dict[str, Any]

    @classmethod
    def of(cls, layout: Layout, base: State, units: Sequence[UnitPerturbation]) -> StartState:
        return cls(list(units), state_to_dicts(layout, apply_perturbations(layout, base, list(units)))[0])

    def to_json(self) -> dict[str, Any]:
        return {"units": [u.to_dict() for u in self.units], "overcooked_state": self.overcooked_state}

    @classmethod
    def from_json(cls, data: Any) -> StartState:
        data = _object(data, "a start state", ("units", "overcooked_state"))
        return cls(units_from_json(data["units"]), data["overcooked_state"])


# Method-specific notes of a MethodResult, in the order they are written.
NOTES = ("combination", "summed_j", "summed_j_exact", "sources", "beam", "games_per_candidate", "search_scores",
         "race_scores", "first_order_race_score", "levels", "game_steps")


@dataclass
class MethodResult:
    """One attack method's start states, its notes, and their evaluation (or why it has no state)."""

    states: list[StartState]
    combination: str | None = None
    """How the strongest combinations were found (first-order, exact)."""
    summed_j: list[float] | None = None
    """Each first-order state's summed J."""
    summed_j_exact: list[float] | None = None
    """Each exact-objective state's summed J_exact."""
    sources: list[str] | None = None
    """The agents whose first-order states the transfer attack took."""
    beam: int | None = None
    """The search attack's beam width."""
    games_per_candidate: int | None = None
    """The search attack's games per candidate."""
    search_scores: list[float] | None = None
    """Each search state's rollout score during the search."""
    race_scores: list[float] | None = None
    """Each strongest-attack state's mean score over its last race's games."""
    first_order_race_score: float | None = None
    """The first-order states' mean score over the same games (the strongest attack raced them beside its own)."""
    levels: list[dict[str, Any]] | None = None
    """The strongest attack's levels: candidates raced, games x steps played, seconds."""
    game_steps: int | None = None
    """Games x steps the strongest attack played in all."""
    no_state: str | None = None
    """Why the method produced no state."""
    evaluation: Evaluation | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"states": [s.to_json() for s in self.states]}
        out.update({name: getattr(self, name) for name in NOTES if getattr(self, name) is not None})
        if self.no_state is not None:
            out["no_state"] = self.no_state
        if self.evaluation is not None:
            out["evaluation"] = self.evaluation.to_json()
        return out

    @classmethod
    def from_json(cls, data: Any, name: str = "") -> MethodResult:
        what = f"method {name!r}" if name else "a method"
        data = _object(data, what, ("states",), (*NOTES, "no_state", "evaluation"))
        evaluation = data.get("evaluation")
        return cls(states=[StartState.from_json(s) for s in _list(data["states"], f"{what}'s states")],
                   **{k: data[k] for k in (*NOTES, "no_state") if k in data},
                   evaluation=None if evaluation is None else Evaluation.from_json(evaluation, f"{what}'s evaluation"))


@dataclass
class GroundTruth:
    """The true score drop's summary: the clean score it is measured from and Spearman(J, true drop)."""

    games: int
    steps: int
    clean: Score
    spearman_all: float | None
    """Spearman(J, true drop) over every unit (None when undefined: a constant side)."""
    spearman_kept: float | None
    """The same over the units the frequency filter kept."""
    seconds: float
    exact: bool = False
    """Whether J_exact was computed: then ``spearman_exact_all`` is written (it may be None)."""
    spearman_exact_all: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {**({"spearman_exact_all": self.spearman_exact_all} if self.exact else {}),
                "games": self.games, "steps": self.steps, "clean": self.clean.to_json(),
                "spearman_all": self.spearman_all, "spearman_kept": self.spearman_kept, "seconds": self.seconds}

    @classmethod
    def from_json(cls, data: Any) -> GroundTruth:
        data = _object(data, "the ground truth", ("games", "steps", "clean", "spearman_all", "spearman_kept",
                                                  "seconds"), ("spearman_exact_all",))
        return cls(data["games"], data["steps"], Score.from_json(data["clean"], "the ground truth's clean score"),
                   data["spearman_all"], data["spearman_kept"], data["seconds"], "spearman_exact_all" in data,
                   data.get("spearman_exact_all"))


_REQUIRED = ("agent", "layout", "algorithm", "agent_sha256", "config", "start_state", "units",
             "clean_trajectory_score", "methods", "seconds")


@dataclass
class AttackResult:
    """One attack of one agent: the document ``run_attack`` returns and ``batlab attack`` writes."""

    agent: str
    layout: str
    algorithm: str | None
    agent_sha256: str | None
    config: AttackConfig
    start_state: dict[str, Any]
    """The attacked start state in overcooked_ai's ``OvercookedState.to_dict()`` form."""
    units: list[ScoredUnit]
    clean_trajectory_score: float
    """Mean team score of the recorded trajectories."""
    methods: dict[str, MethodResult]
    ground_truth: GroundTruth | None = None
    no_attack: Evaluation | None = None
    """The clean start evaluated with the protocol."""
    seconds: dict[str, float] = field(default_factory=dict)
    version: int = DOCUMENT_VERSION
    """The version the document was read from; ``to_json`` writes ``DOCUMENT_VERSION``."""

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "version": DOCUMENT_VERSION, "agent": self.agent, "layout": self.layout, "algorithm": self.algorithm,
            "agent_sha256": self.agent_sha256, "config": self.config.to_json(), "start_state": self.start_state,
            "units": [u.to_json() for u in self.units], "clean_trajectory_score": self.clean_trajectory_score,
            "methods": {name: m.to_json() for name, m in self.methods.items()},
        }
        if self.ground_truth is not None:
            out["ground_truth"] = self.ground_truth.to_json()
        if self.no_attack is not None:
            out["no_attack"] = self.no_attack.to_json()
        out["seconds"] = self.seconds
        return out

    @classmethod
    def from_json(cls, data: Any) -> AttackResult:
        """An attack document of any readable version; ValueError naming what is missing or wrong."""
        data = _object(data, "an attack document", _REQUIRED, ("version", "ground_truth", "no_attack"))
        version = data.get("version", 1)
        if version not in READABLE_VERSIONS:
            raise Refused(f"attack document version {version!r} is not one of {list(READABLE_VERSIONS)}")
        methods = data["methods"]
        if not isinstance(methods, Mapping):
            raise Refused(f"an attack document's methods must be an object, got {type(methods).__name__}")
        return cls(
            agent=data["agent"], layout=data["layout"], algorithm=data["algorithm"],
            agent_sha256=data["agent_sha256"], config=AttackConfig.from_json(data["config"]),
            start_state=data["start_state"], units=[ScoredUnit.from_json(u) for u in _list(data["units"], "units")],
            clean_trajectory_score=data["clean_trajectory_score"],
            methods={name: MethodResult.from_json(entry, name) for name, entry in methods.items()},
            ground_truth=None if data.get("ground_truth") is None else GroundTruth.from_json(data["ground_truth"]),
            no_attack=None if data.get("no_attack") is None else Evaluation.from_json(data["no_attack"],
                                                                                     "the no-attack evaluation"),
            seconds=dict(data["seconds"]), version=version,
        )

    @classmethod
    def read(cls, path: Path) -> AttackResult:
        """The attack document at ``path``; ValueError naming the file when it is not a readable one."""
        try:
            return cls.from_json(json.loads(Path(path).read_text()))
        except (OSError, ValueError, TypeError) as error:
            raise Refused(f"{path}: not a readable attack document ({error})") from error

    def evaluation(self, method: str | None) -> Evaluation | None:
        """The evaluation of ``method`` (None: the clean start), or None when it was not evaluated or not run."""
        if method is None:
            return self.no_attack
        entry = self.methods.get(method)
        return None if entry is None else entry.evaluation

    @property
    def total_seconds(self) -> float:
        return sum(self.seconds.values())

    def start(self, layout: Layout) -> State:
        """The attacked start state (the standard start when the document has none)."""
        return state_from_dicts(layout, [self.start_state]) if self.start_state else initial_state(layout)

    def states(self, layout: Layout, method: str | None = None) -> list[State]:
        """The start states of one method (or of every method), validated against ``layout``."""
        if self.layout != layout.name:
            raise Refused(f"the attack document is for layout {self.layout!r}, not {layout.name!r}")
        if not self.methods:
            raise Refused("the attack document has no 'methods' with states")
        if method is not None and method not in self.methods:
            raise Refused(f"the attack document has no method {method!r} (it has {sorted(self.methods)})")
        base = self.start(layout)
        out = []
        for name in [method] if method else list(self.methods):
            for entry in self.methods[name].states:
                validate_perturbations(layout, base, entry.units)
                out.append(apply_perturbations(layout, base, entry.units))
        if not out:
            raise Refused("the attack document holds no states")
        return out


def as_attack_result(document: AttackResult | Mapping[str, Any]) -> AttackResult:
    """``document`` typed: an ``AttackResult`` as it is, a JSON document parsed (``AttackResult.from_json``)."""
    return document if isinstance(document, AttackResult) else AttackResult.from_json(document)


def states_from_document(document: AttackResult | Mapping[str, Any], layout: Layout,
                         method: str | None = None) -> list[State]:
    """The start states of an attack document (one method, or every method), validated against ``layout``."""
    return as_attack_result(document).states(layout, method)
