"""Experiment specs (TOML): which agents to train or reuse, how to attack them and which defenses to run.

A spec names layouts, algorithms and seeds (the agents of the attack figure), the training budgets, the attack's
settings (``AttackConfig`` fields) and methods, the defense methods with the agents they start from, and the
evaluation protocol. ``load_spec("laptop")`` and ``load_spec("paper")`` read the two shipped specs in
``core/experiments/specs/``; any other argument is a path. Every error names the key and what is wrong.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from core.attack.engine import METHODS as ATTACK_METHODS
from core.attack.engine import AttackConfig
from core.defense.jobs import METHODS as DEFENSE_METHODS
from core.sim.layouts import LAYOUT_NAMES

SPEC_DIR = Path(__file__).resolve().parent / "specs"
ALGORITHMS = ("sp", "fcp")


@dataclass(frozen=True)
class TrainSettings:
    """Training of the agents the grid needs (skipped for agents that already exist when ``reuse``)."""

    sp_steps: int = 4_000_000
    fcp_steps: int = 8_000_000
    reuse: bool = True
    """Use an agent that already exists in the agents folder (the shipped checkpoints) instead of training it."""
    ppo: dict[str, Any] = field(default_factory=dict)
    """PPOConfig overrides for every training task."""
    layout_ppo: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per-layout PPOConfig overrides (e.g. the entropy schedule of the larger layouts)."""
    fcp_ppo: dict[str, Any] = field(default_factory=dict)
    """PPOConfig overrides for FCP training."""
    fcp_self_play_share: float = 0.0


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
    steps: int = 1_000_000
    attack_states: int = 5
    random_states: int = 5
    kickstart: dict[str, Any] = field(default_factory=dict)
    ppo: dict[str, Any] = field(default_factory=dict)
    attack: AttackConfig = field(default_factory=AttackConfig)
    """Settings of the Table-I measurement (No attack / Random / Our attack on each agent)."""


@dataclass(frozen=True)
class ExperimentSpec:
    name: str
    layouts: tuple[str, ...]
    algorithms: tuple[str, ...] = ALGORITHMS
    seeds: tuple[int, ...] = (0, 1, 2)
    fcp_seeds: tuple[int, ...] = (0,)
    partner_seeds: dict[str, tuple[int, ...]] = field(default_factory=dict)
    """Per layout, the SP seeds an FCP agent trains against (default: ``seeds``)."""
    train: TrainSettings = field(default_factory=TrainSettings)
    attack: AttackSettings = field(default_factory=AttackSettings)
    defense: DefenseSettings = field(default_factory=DefenseSettings)
    eval_games: int = 100
    eval_steps: int = 800
    max_attempts: int = 2
    """A failed task is tried this many times in all before it is reported."""

    def partners(self, layout: str) -> tuple[int, ...]:
        return self.partner_seeds.get(layout, self.seeds)


def _check_keys(where: str, data: dict[str, Any], cls) -> None:
    if not isinstance(data, dict):
        raise ValueError(f"spec: [{where}] must be a table, got {type(data).__name__}")  # noqa: TRY004 - a spec error
    unknown = set(data) - {f.name for f in fields(cls)}
    if unknown:
        raise ValueError(f"spec: unknown key(s) {sorted(unknown)} in [{where}]; allowed: "
                         f"{sorted(f.name for f in fields(cls))}")


def _attack_config(where: str, data: dict[str, Any]) -> AttackConfig:
    _check_keys(where, data, AttackConfig)
    config = AttackConfig(**data)
    try:
        config.validate()
    except ValueError as error:
        raise ValueError(f"spec: [{where}]: {error}") from None
    return config


def _positive(where: str, name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"spec: {where}.{name} must be a positive integer, got {value!r}")


def parse_spec(data: dict[str, Any], *, name: str = "custom") -> ExperimentSpec:
    """Validate a spec given as a dict (parsed TOML)."""
    data = dict(data)
    _check_keys("top level", data, ExperimentSpec)
    data.setdefault("name", name)
    if "layouts" not in data or not data["layouts"]:
        raise ValueError("spec: 'layouts' is required and must list at least one layout")
    for layout in data["layouts"]:
        if layout not in LAYOUT_NAMES:
            raise ValueError(f"spec: unknown layout {layout!r} in 'layouts'; choose from {list(LAYOUT_NAMES)}")
    for algorithm in data.get("algorithms", ALGORITHMS):
        if algorithm not in ALGORITHMS:
            raise ValueError(f"spec: unknown algorithm {algorithm!r}; choose from {list(ALGORITHMS)}")
    for key in ("seeds", "fcp_seeds"):
        seeds = data.get(key, (0,))
        if not isinstance(seeds, list | tuple) or not seeds or any(not isinstance(s, int) or s < 0 for s in seeds):
            raise ValueError(f"spec: {key!r} must be a non-empty list of non-negative integers, got {seeds!r}")
    for key in ("eval_games", "eval_steps", "max_attempts"):
        if key in data:
            _positive("top level", key, data[key])
    train = data.pop("train", {})
    _check_keys("train", train, TrainSettings)
    for key in ("sp_steps", "fcp_steps"):
        if key in train:
            _positive("train", key, train[key])
    attack = dict(data.pop("attack", {}))
    _check_keys("attack", attack, AttackSettings)
    for method in attack.get("methods", AttackSettings.methods):
        if method not in ATTACK_METHODS:
            raise ValueError(f"spec: unknown attack method {method!r}; choose from {list(ATTACK_METHODS)}")
    attack_config = _attack_config("attack.config", attack.pop("config", {}))
    defense = dict(data.pop("defense", {}))
    _check_keys("defense", defense, DefenseSettings)
    for method in defense.get("methods", DefenseSettings.methods):
        if method not in DEFENSE_METHODS:
            raise ValueError(f"spec: unknown defense method {method!r}; choose from {list(DEFENSE_METHODS)}")
    for algorithm in defense.get("algorithms", ("sp",)):
        if algorithm not in data.get("algorithms", ALGORITHMS):
            raise ValueError(f"spec: defense.algorithms has {algorithm!r}, which the spec's 'algorithms' do not train")
    if "steps" in defense:
        _positive("defense", "steps", defense["steps"])
    defense_attack = _attack_config("defense.attack", defense.pop("attack", {}))
    partner_seeds = {layout: tuple(seeds) for layout, seeds in data.pop("partner_seeds", {}).items()}
    tuples = {k: tuple(v) for k, v in data.items() if k in ("layouts", "algorithms", "seeds", "fcp_seeds")}
    return ExperimentSpec(
        **{**data, **tuples}, partner_seeds=partner_seeds, train=TrainSettings(**train),
        attack=AttackSettings(**{**attack, "methods": tuple(attack.get("methods", AttackSettings.methods))},
                              config=attack_config),
        defense=DefenseSettings(**{**defense, **{k: tuple(defense[k]) for k in ("methods", "algorithms", "seeds")
                                                 if k in defense}}, attack=defense_attack),
    )


def load_spec(name_or_path: str | Path) -> ExperimentSpec:
    """A shipped spec by name (``laptop``, ``paper``) or a TOML file."""
    path = SPEC_DIR / f"{name_or_path}.toml" if str(name_or_path) in shipped_specs() else Path(name_or_path)
    if not path.is_file():
        raise ValueError(f"no spec {str(name_or_path)!r}: neither a shipped spec ({shipped_specs()}) nor a file")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"spec {path}: not valid TOML: {error}") from None
    return parse_spec(data, name=path.stem)


def shipped_specs() -> list[str]:
    return sorted(p.stem for p in SPEC_DIR.glob("*.toml"))
