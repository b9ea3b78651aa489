"""Experiment specs (TOML): which agents to train or reuse, how to attack them, which defenses to run and which
agents to measure for Table I.

A spec names layouts, algorithms and seeds (the agents of the attack figure; per layout where the layouts differ),
the training recipes (budgets and ``PPOConfig`` overrides, per layout and for FCP), the attack's settings
(``AttackConfig`` fields) and methods, the defense methods with the agents they start from and their budgets, and
the evaluation protocol. ``load_spec(name)`` reads a shipped spec of ``core/experiments/specs/`` (``laptop``,
``paper``, ``defense``: Table I of the shipped agents, ``queue``: the recipes of every shipped agent); any other
argument is a path. Every error names the key and what is wrong.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from core.attack.engine import METHODS as ATTACK_METHODS
from core.attack.engine import AttackConfig
from core.defense.config import METHODS as DEFENSE_METHODS
from core.errors import Refused
from core.sim.layouts import layout_names
from core.training.ppo import PPOConfig

SPEC_DIR = Path(__file__).resolve().parent / "specs"
ALGORITHMS = ("sp", "fcp")
AGENT_NAME = re.compile(r"^(sp|fcp)-s(\d+)$")


@dataclass(frozen=True)
class TrainSettings:
    """Training of the agents the grid needs (skipped for agents that already exist when ``reuse``)."""

    sp_steps: int = 4_000_000
    fcp_steps: int = 8_000_000
    layout_sp_steps: dict[str, int] = field(default_factory=dict)
    """Per-layout SP budgets (e.g. double_counters' 6M steps)."""
    reuse: bool = True
    """Use an agent that already exists in the agents folder (the shipped checkpoints) instead of training it."""
    ppo: dict[str, Any] = field(default_factory=dict)
    """PPOConfig overrides for every training task."""
    layout_ppo: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per-layout PPOConfig overrides (e.g. the entropy schedule of the larger layouts)."""
    fcp_ppo: dict[str, Any] = field(default_factory=dict)
    """PPOConfig overrides for FCP training (applied after the layout's)."""
    fcp_self_play_share: float = 0.0
    """FCP's share of self-play games at the end of its schedule."""
    fcp_self_play_share_start: float | None = None
    """FCP's self-play share at step 0, falling linearly to ``fcp_self_play_share`` (default: constant)."""
    layout_fcp_self_play_share: dict[str, float] = field(default_factory=dict)
    layout_fcp_self_play_share_start: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class AttackSettings:
    methods: tuple[str, ...] = ("first-order", "random", "random-f", "transfer")
    ground_truth: bool = True
    config: AttackConfig = field(default_factory=AttackConfig)


@dataclass(frozen=True)
class DefenseSettings:
    methods: tuple[str, ...] = ("bat", "extra", "divstart", "radial")
    algorithms: tuple[str, ...] = ("sp",)
    """Which agents are defended: BAT+SP / BAT+FCP and the baselines (RADIAL always starts from scratch)."""
    seeds: tuple[int, ...] = (0,)
    method_algorithms: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Per method, the algorithms whose agents it defends (default: ``algorithms``; RADIAL only ever SP)."""
    parents: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Per layout, the agents defended (``["sp-s0", "fcp-s1"]``; default: ``algorithms`` x ``seeds``)."""
    steps: int = 1_000_000
    method_steps: dict[str, int] = field(default_factory=dict)
    """Per-method budgets (RADIAL trains from scratch), over ``steps``."""
    layout_method_steps: dict[str, dict[str, int]] = field(default_factory=dict)
    """Per-layout, per-method budgets, over ``method_steps``."""
    attack_states: int = 5
    random_states: int = 5
    kickstart: dict[str, Any] = field(default_factory=dict)
    ppo: dict[str, Any] = field(default_factory=dict)
    attack: AttackConfig = field(default_factory=AttackConfig)
    """Settings of the Table-I measurement (No attack / Random / Our attack on each agent)."""

    def budget(self, method: str, layout: str) -> int:
        return self.layout_method_steps.get(layout, {}).get(method, self.method_steps.get(method, self.steps))


@dataclass(frozen=True)
class MeasureSettings:
    """Table-I measurements beyond the grid's own defenses."""

    shipped: bool = False
    """Measure every defended agent of the layouts found in the agents folder and the agent it started from."""
    measurements: str | None = None
    """A JSON file of measurements (relative to the repository): a measure task found there (same agent weights,
    same settings) is not run again, and what the grid measures is exported into it."""
    strongest: str | None = None
    """A folder of the strongest attack's documents (relative to the repository; ``batlab strongest-report
    --table-i`` writes them): Table I gains a "Strongest attack" row read from them, pending where an agent has
    none for its weights and settings."""


@dataclass(frozen=True)
class ExperimentSpec:
    name: str
    layouts: tuple[str, ...]
    algorithms: tuple[str, ...] = ALGORITHMS
    seeds: tuple[int, ...] = (0, 1, 2)
    fcp_seeds: tuple[int, ...] = (0,)
    layout_seeds: dict[str, tuple[int, ...]] = field(default_factory=dict)
    """Per layout, the SP seeds (default: ``seeds``)."""
    layout_fcp_seeds: dict[str, tuple[int, ...]] = field(default_factory=dict)
    """Per layout, the FCP seeds (default: ``fcp_seeds``)."""
    partner_seeds: dict[str, tuple[int, ...]] = field(default_factory=dict)
    """Per layout, the SP seeds an FCP agent trains against (default: the layout's SP seeds)."""
    train: TrainSettings = field(default_factory=TrainSettings)
    attack: AttackSettings = field(default_factory=AttackSettings)
    defense: DefenseSettings = field(default_factory=DefenseSettings)
    measure: MeasureSettings = field(default_factory=MeasureSettings)
    eval_games: int = 100
    eval_steps: int = 800
    max_attempts: int = 2
    """A failed task is tried this many times in all before it is reported."""
    out: str | None = None
    """The report folder, relative to the repository (default ``docs/results/<name>``)."""
    summary: bool = True
    """Write the task summary (``README.md``) into the report folder."""

    def sp_seeds(self, layout: str) -> tuple[int, ...]:
        return self.layout_seeds.get(layout, self.seeds)

    def fcp_seeds_of(self, layout: str) -> tuple[int, ...]:
        return self.layout_fcp_seeds.get(layout, self.fcp_seeds)

    def partners(self, layout: str) -> tuple[int, ...]:
        return self.partner_seeds.get(layout, self.sp_seeds(layout))

    def parents(self, layout: str) -> tuple[str, ...]:
        """The agents (names within ``layout``) that the defenses start from."""
        default = tuple(f"{a}-s{s}" for a in self.defense.algorithms for s in self.defense.seeds)
        return self.defense.parents.get(layout, default)


def _check_keys(where: str, data: dict[str, Any], cls) -> None:
    if not isinstance(data, dict):
        raise Refused(f"spec: [{where}] must be a table, got {type(data).__name__}")  # noqa: TRY004 - a spec error
    unknown = set(data) - {f.name for f in fields(cls)}
    if unknown:
        raise Refused(f"spec: unknown key(s) {sorted(unknown)} in [{where}]; allowed: "
                         f"{sorted(f.name for f in fields(cls))}")


def _attack_config(where: str, data: dict[str, Any]) -> AttackConfig:
    _check_keys(where, data, AttackConfig)
    config = AttackConfig(**data)
    try:
        config.validate()
    except ValueError as error:
        raise Refused(f"spec: [{where}]: {error}") from None
    return config


def _positive(where: str, name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise Refused(f"spec: {where}.{name} must be a positive integer, got {value!r}")


def _seeds(where: str, seeds: Any) -> tuple[int, ...]:
    if (not isinstance(seeds, list | tuple) or not seeds
            or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds)):
        raise Refused(f"spec: {where!r} must be a non-empty list of non-negative integers, got {seeds!r}")
    return tuple(seeds)


def _share(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 1:
        raise Refused(f"spec: {where} must be a number between 0 and 1, got {value!r}")
    return float(value)


def _per_layout(where: str, data: Any, layouts: tuple[str, ...]) -> dict[str, Any]:
    """A table keyed by layouts of the spec."""
    if not isinstance(data, dict):
        raise Refused(f"spec: {where} must be a table keyed by layout, got {type(data).__name__}")
    for layout in data:
        if layout not in layouts:
            raise Refused(f"spec: {where} names layout {layout!r}, which is not in the spec's 'layouts' "
                             f"{list(layouts)}")
    return dict(data)


def _ppo(where: str, overrides: Any) -> dict[str, Any]:
    if not isinstance(overrides, dict):
        raise Refused(f"spec: {where} must be a table of PPOConfig fields, got {type(overrides).__name__}")
    unknown = set(overrides) - {f.name for f in fields(PPOConfig)}
    if unknown:
        raise Refused(f"spec: unknown PPOConfig field(s) {sorted(unknown)} in {where}")
    return dict(overrides)


def _train(train: dict[str, Any], layouts: tuple[str, ...]) -> TrainSettings:
    train = dict(train)
    _check_keys("train", train, TrainSettings)
    for key in ("sp_steps", "fcp_steps"):
        if key in train:
            _positive("train", key, train[key])
    for key in ("ppo", "fcp_ppo"):
        train[key] = _ppo(f"train.{key}", train.get(key, {}))
    train["layout_ppo"] = {layout: _ppo(f"train.layout_ppo.{layout}", ppo)
                           for layout, ppo in _per_layout("train.layout_ppo", train.get("layout_ppo", {}),
                                                          layouts).items()}
    for layout, steps in _per_layout("train.layout_sp_steps", train.get("layout_sp_steps", {}), layouts).items():
        _positive("train.layout_sp_steps", layout, steps)
    for key in ("fcp_self_play_share", "fcp_self_play_share_start"):
        if train.get(key) is not None:
            train[key] = _share(f"train.{key}", train[key])
    for key in ("layout_fcp_self_play_share", "layout_fcp_self_play_share_start"):
        train[key] = {layout: _share(f"train.{key}.{layout}", share)
                      for layout, share in _per_layout(f"train.{key}", train.get(key, {}), layouts).items()}
    return TrainSettings(**train)


def _defense(defense: dict[str, Any], layouts: tuple[str, ...], algorithms: tuple[str, ...]) -> DefenseSettings:
    defense = dict(defense)
    _check_keys("defense", defense, DefenseSettings)
    for method in defense.get("methods", DefenseSettings.methods):
        if method not in DEFENSE_METHODS:
            raise Refused(f"spec: unknown defense method {method!r}; choose from {list(DEFENSE_METHODS)}")
    for algorithm in defense.get("algorithms", ("sp",)) if defense.get("methods", DefenseSettings.methods) else ():
        if algorithm not in algorithms:
            raise Refused(f"spec: defense.algorithms has {algorithm!r}, which the spec's 'algorithms' do not train")
    if "steps" in defense:
        _positive("defense", "steps", defense["steps"])
    parents = _per_layout("defense.parents", defense.pop("parents", {}), layouts)
    for layout, names in parents.items():
        if not isinstance(names, list) or not names:
            raise Refused(f"spec: defense.parents.{layout} must be a non-empty list of agent names, got {names!r}")
        for name in names:
            match = AGENT_NAME.match(str(name))
            if match is None or match.group(1) not in algorithms:
                raise Refused(f"spec: defense.parents.{layout} has {name!r}; expected names like 'sp-s0' or "
                                 f"'fcp-s1' of the spec's algorithms {list(algorithms)}")
    method_steps = dict(defense.pop("method_steps", {}))
    layout_steps = _per_layout("defense.layout_method_steps", defense.pop("layout_method_steps", {}), layouts)
    for where, table in [("defense.method_steps", method_steps)] + [
            (f"defense.layout_method_steps.{layout}", steps) for layout, steps in layout_steps.items()]:
        for method, steps in dict(table).items():
            if method not in DEFENSE_METHODS:
                raise Refused(f"spec: {where} names unknown defense method {method!r}")
            _positive(where, method, steps)
    method_algorithms = dict(defense.pop("method_algorithms", {}))
    for method, chosen in method_algorithms.items():
        if method not in DEFENSE_METHODS:
            raise Refused(f"spec: defense.method_algorithms names unknown defense method {method!r}")
        if not isinstance(chosen, list) or any(a not in algorithms for a in chosen):
            raise Refused(f"spec: defense.method_algorithms.{method} must list algorithms of the spec "
                             f"{list(algorithms)}, got {chosen!r}")
    config = _attack_config("defense.attack", defense.pop("attack", {}))
    tuples = {k: tuple(defense[k]) for k in ("methods", "algorithms", "seeds") if k in defense}
    return DefenseSettings(**{**defense, **tuples}, parents={k: tuple(v) for k, v in parents.items()},
                           method_algorithms={k: tuple(v) for k, v in method_algorithms.items()},
                           method_steps=method_steps, layout_method_steps=layout_steps, attack=config)


def parse_spec(data: dict[str, Any], *, name: str = "custom") -> ExperimentSpec:
    """Validate a spec given as a dict (parsed TOML)."""
    data = dict(data)
    _check_keys("top level", data, ExperimentSpec)
    data.setdefault("name", name)
    if "layouts" not in data or not data["layouts"]:
        raise Refused("spec: 'layouts' is required and must list at least one layout")
    for layout in data["layouts"]:
        if layout not in layout_names():
            raise Refused(f"spec: unknown layout {layout!r} in 'layouts'; choose from {list(layout_names())}")
    layouts = tuple(data["layouts"])
    for algorithm in data.get("algorithms", ALGORITHMS):
        if algorithm not in ALGORITHMS:
            raise Refused(f"spec: unknown algorithm {algorithm!r}; choose from {list(ALGORITHMS)}")
    algorithms = tuple(data.get("algorithms", ALGORITHMS))
    for key in ("seeds", "fcp_seeds"):
        if key in data:
            data[key] = _seeds(key, data[key])
    for key in ("layout_seeds", "layout_fcp_seeds", "partner_seeds"):
        data[key] = {layout: _seeds(f"{key}.{layout}", seeds)
                     for layout, seeds in _per_layout(key, data.get(key, {}), layouts).items()}
    for key in ("eval_games", "eval_steps", "max_attempts"):
        if key in data:
            _positive("top level", key, data[key])
    attack = dict(data.pop("attack", {}))
    _check_keys("attack", attack, AttackSettings)
    for method in attack.get("methods", AttackSettings.methods):
        if method not in ATTACK_METHODS:
            raise Refused(f"spec: unknown attack method {method!r}; choose from {list(ATTACK_METHODS)}")
    attack_config = _attack_config("attack.config", attack.pop("config", {}))
    measure = data.pop("measure", {})
    _check_keys("measure", measure, MeasureSettings)
    train, defense = _train(data.pop("train", {}), layouts), _defense(data.pop("defense", {}), layouts, algorithms)
    return ExperimentSpec(
        **{**data, "layouts": layouts, "algorithms": algorithms}, train=train, defense=defense,
        attack=AttackSettings(**{**attack, "methods": tuple(attack.get("methods", AttackSettings.methods))},
                              config=attack_config),
        measure=MeasureSettings(**measure),
    )


def load_spec(name_or_path: str | Path) -> ExperimentSpec:
    """A shipped spec by name (``laptop``, ``paper``, ``defense``, ``queue``) or a TOML file."""
    path = SPEC_DIR / f"{name_or_path}.toml" if str(name_or_path) in shipped_specs() else Path(name_or_path)
    if not path.is_file():
        raise Refused(f"no spec {str(name_or_path)!r}: neither a shipped spec ({shipped_specs()}) nor a file")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise Refused(f"spec {path}: not valid TOML: {error}") from None
    return parse_spec(data, name=path.stem)


def shipped_specs() -> list[str]:
    return sorted(p.stem for p in SPEC_DIR.glob("*.toml"))
