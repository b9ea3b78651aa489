"""The settings of a defense run (``DefenseSpec``), of BAT's kick-start (``KickstartConfig``) and BAT's named recipes
(``BAT_RECIPES``), importable without torch (the command line builds its options from them)."""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from core.attack.config import AttackConfig
from core.constants import BAT_ALPHA, BAT_BETA, BAT_TEMPERATURE
from core.errors import Refused
from core.training.config import FAST_UPDATES, PPOConfig

METHODS = ("bat", "extra", "divstart", "radial")
FINETUNE_LEARNING_RATE = 1e-4
"""PPO's learning rate in every fine-tune (bat, extra, divstart; RADIAL trains from scratch at PPO's default)."""
FINETUNE_VF_COEF = 0.05
"""PPO's value-loss coefficient in every fine-tune (RADIAL: PPO's default)."""


@dataclass(frozen=True)
class KickstartConfig:
    """The paper's kick-start hyperparameters (defaults) and batlab's choices where it is silent."""

    temperature: float = BAT_TEMPERATURE
    """Distillation temperature T of the teacher's and student's action distributions."""
    alpha: float = BAT_ALPHA
    """Value slack alpha: the student's value may differ from the teacher's by alpha |V| unpenalised."""
    beta: float = BAT_BETA
    """Weight beta of the perturbed-state loss L_p in L = L_o + beta L_p."""
    learning_rate: float = 1e-3
    """Adam learning rate of the kick-start."""
    epochs: int = 100
    """Kick-start epochs at most (the one with the best validation loss is kept)."""
    patience: int | None = None
    """Stop once this many epochs in a row brought no new best validation loss (an improvement counts when it is
    more than ``min_improvement`` of the best so far); None: every epoch (the paper)."""
    min_improvement: float = 0.0
    """Relative drop of the best validation loss that counts as an improvement for ``patience`` (0.01: 1%)."""
    validation_fraction: float = 0.3
    """Share of the recorded trajectories held out for validation (the split is by trajectory)."""
    batch_size: int = 1024
    """Samples per kick-start minibatch."""
    trajectories: int = 20
    """Trajectories of the original agent recorded for the kick-start dataset."""
    trajectory_steps: int = 800
    """Steps per recorded trajectory."""

    def validate(self) -> None:
        if self.temperature <= 0:
            raise Refused(f"the temperature T must be positive, got {self.temperature}")
        if self.alpha < 0:
            raise Refused(f"alpha must be non-negative, got {self.alpha}")
        if self.beta < 0:
            raise Refused(f"beta must be non-negative, got {self.beta}")
        if self.learning_rate <= 0:
            raise Refused(f"the kick-start learning rate must be positive, got {self.learning_rate}")
        if not 0 < self.validation_fraction < 1:
            raise Refused(f"validation_fraction must be in (0, 1), got {self.validation_fraction}")
        if self.trajectories < 2:
            raise Refused(
                f"the kick-start needs at least 2 trajectories (train and validation), got {self.trajectories}")
        for name in ("epochs", "batch_size", "trajectory_steps"):
            if getattr(self, name) < 1:
                raise Refused(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.patience is not None and self.patience < 1:
            raise Refused(f"patience must be at least 1 epoch (or None: every epoch), got {self.patience}")
        if not 0 <= self.min_improvement < 1:
            raise Refused(f"min_improvement must be in [0, 1), got {self.min_improvement}")


@dataclass(frozen=True)
class DefenseSpec:
    """What to defend and how; ``ppo`` overrides fields of the shared ``PPOConfig``."""

    method: str
    """The defense: bat, extra, divstart or radial."""
    agent: str
    """The agent to defend (radial: the SP agent it is compared with)."""
    steps: int = 1_000_000
    """PPO steps of the fine-tune (for ``radial``: of the whole from-scratch training). The paper used 8e6. BAT's
    command and dashboard job take their recipe's (``BAT_RECIPES``) unless given."""
    attack_states: int = 5
    """Top first-order attack states in the perturbed set."""
    random_states: int = 5
    """Random feasible states in the perturbed set."""
    kickstart: KickstartConfig = field(default_factory=KickstartConfig)
    """BAT's kick-start settings."""
    attack: AttackConfig = field(default_factory=AttackConfig)
    """How the first-order states of the perturbed set are scored."""
    ppo: dict[str, Any] = field(default_factory=dict)
    """PPOConfig fields that override the fine-tune's (or RADIAL's training's) PPO settings."""
    eval_games: int = 100
    """Games of the new agent's final evaluation."""
    eval_steps: int = 800
    """Steps per game of the final evaluation."""
    seed: int = 0
    """Seed of this run's PPO (and kick-start split); the new agent's id keeps its parent's seed."""

    def validate(self) -> None:
        if self.method not in METHODS:
            raise Refused(f"unknown defense method {self.method!r}; choose from {list(METHODS)}")
        if self.steps < 1:
            raise Refused(f"steps must be at least 1, got {self.steps}")
        if self.method in ("bat", "divstart") and self.attack_states + self.random_states < 1:
            raise Refused("the perturbed set is empty: ask for at least one attack or random state")
        if self.attack_states < 0 or self.random_states < 0:
            raise Refused("attack_states and random_states must be non-negative")
        if self.eval_games < 1 or self.eval_steps < 1:
            raise Refused("eval_games and eval_steps must be at least 1")
        self.kickstart.validate()
        self.attack.validate()
        unknown = set(self.ppo) - set(PPOConfig.__dataclass_fields__)
        if unknown:
            raise Refused(f"unknown PPO settings {sorted(unknown)}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class BatRecipe:
    """A named BAT recipe: the fine-tune's steps and the kick-start's stopping rule (every other setting is the
    spec's). docs/results/bat-ablation.md measured what each buys."""

    name: str
    steps: int
    """PPO fine-tuning steps (the learning rate anneals to 0 over them)."""
    kickstart: dict[str, Any]
    """The kick-start settings the recipe sets (``KickstartConfig`` fields)."""
    about: str
    """One line for --help and the docs."""
    ppo: dict[str, Any] = field(default_factory=dict)
    """PPO settings of the fine-tune the recipe sets (``DefenseSpec.ppo`` entries given explicitly win)."""

    def applied(self, spec: DefenseSpec, *, keep: Collection[str] = ()) -> DefenseSpec:
        """``spec`` with this recipe's settings except those named in ``keep`` (given explicitly: ``steps``,
        ``kickstart.patience``, ...); ``Refused`` for a method other than BAT."""
        if spec.method != "bat":
            raise Refused(f"recipes are BAT's; {spec.method!r} takes its settings as given (--steps)")
        kickstart = replace(spec.kickstart, **{k: v for k, v in self.kickstart.items() if f"kickstart.{k}" not in keep})
        return replace(spec, steps=spec.steps if "steps" in keep else self.steps, kickstart=kickstart,
                       ppo={**self.ppo, **spec.ppo})

    def filled(self, data: dict[str, Any]) -> dict[str, Any]:
        """A BAT spec as JSON (``DefenseSpec``'s fields, any left out) with this recipe's settings where it gives
        none, and the recipe's name under ``recipe`` (the dashboard's job, stored so that it resumes the same)."""
        given = data.get("kickstart") or {}
        kickstart = {**self.kickstart, **given} if isinstance(given, dict) else given
        steps = self.steps if data.get("steps") is None else data["steps"]
        given_ppo = data.get("ppo") or {}
        ppo = {**self.ppo, **given_ppo} if isinstance(given_ppo, dict) else given_ppo
        return {**data, "recipe": self.name, "steps": steps, "kickstart": kickstart, "ppo": ppo}


BAT_RECIPES = {
    "paper": BatRecipe("paper", 1_000_000, {"epochs": 100, "patience": None, "min_improvement": 0.0},
                       "the paper's 100-epoch kick-start and 1M fine-tuning steps (Table I's BAT agents; about 15 "
                       "minutes on coordination_ring here)"),
    "fast": BatRecipe("fast", 1_000_000, {"epochs": 100, "patience": 5, "min_improvement": 0.01},
                      "the kick-start stopped once validation stops improving, 1M fine-tuning steps in the fast "
                      "self-play recipe's update shape (about 4 minutes on coordination_ring here: "
                      "docs/results/bat-ablation.md)", ppo=dict(FAST_UPDATES)),
}
"""BAT's recipes by name. The default is the cheapest measured recipe that keeps at least 90% of the ``paper``
recipe's clean score and its score under the first-order attack on the layouts measured (docs/results/bat-ablation.md:
coordination_ring over three fine-tuning seeds, cross over one): ``fast``, the default of ``batlab defend bat`` and of
the dashboard's BAT job. ``paper`` remakes Table I's agents."""
DEFAULT_BAT_RECIPE = "fast"


def bat_recipe(name: str | None) -> BatRecipe:
    """The recipe called ``name`` (None: the default); ``Refused`` naming the known ones."""
    name = DEFAULT_BAT_RECIPE if name is None else name
    if name not in BAT_RECIPES:
        raise Refused(f"unknown BAT recipe {name!r}; choose from {sorted(BAT_RECIPES)}")
    return BAT_RECIPES[name]
