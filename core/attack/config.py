"""The settings of one attack (``AttackConfig``); the defaults are the paper's."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

from core.constants import DEFAULT_GAMES, DEFAULT_STEPS
from core.errors import Refused

DEFAULT_TRAJECTORIES = 20
"""The agent's recorded games from which J and the frequency filter are computed."""
DEFAULT_TRAJECTORY_STEPS = 800
DEFAULT_P_FREQ = 0.05
"""A unit whose object already lies at its cell in more of the recorded states than this is filtered out."""

_AT_LEAST_ONE = ("trajectories", "trajectory_steps", "eval_games", "eval_steps", "ground_truth_games", "search_games",
                 "search_beam", "strongest_games", "strongest_early_games", "strongest_beam", "strongest_first_steps")
LATER_SETTINGS = ("strongest_pool", "strongest_prior", "strongest_screen", "strongest_games", "strongest_early_games",
                  "strongest_beam", "strongest_first_steps", "strongest_keep")
"""Settings added after Table I's cells were committed; ``to_key`` leaves them out at their defaults."""
STRONGEST_PRIORS = ("j", "exact")
"""The cheap scores the strongest attack may propose its units by: J (equation 4) or J_exact."""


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
    """Evaluation steps per game (also the steps of the ground truth's and the search attack's games)."""
    ground_truth_games: int = DEFAULT_GAMES
    """Games per unit for the ground truth (the true score drop of every unit)."""
    search_games: int = 30
    """Games per candidate in the search attack's rollouts."""
    search_beam: int = 1
    """Beam width of the search attack (1 = greedy)."""
    strongest_pool: int = 12
    """Units the strongest attack proposes per level by the largest cheap score (0 = every unit)."""
    strongest_prior: str = "j"
    """The cheap score that proposes them: "j" (equation 4) or "exact" (J_exact, seconds more)."""
    strongest_screen: bool = True
    """The strongest attack's first level races every single unit (a screen), and its best join the proposed ones."""
    strongest_games: int = 16
    """Games per candidate in the strongest attack's last race, which ranks its k states (common random numbers)."""
    strongest_early_games: int = 8
    """Games per candidate in the races of the earlier levels, which only choose the beam."""
    strongest_beam: int = 4
    """States the strongest attack keeps from one level to the next."""
    strongest_first_steps: int = 100
    """Steps before the race's first halving (then at twice, four times that, ... until eval_steps)."""
    strongest_keep: float = 0.5
    """Fraction of a race's candidates that stay at each halving (never fewer than the beam, or k at the end)."""
    seed: int = 0
    """Seed of the trajectories, the random states and every evaluation."""

    def validate(self) -> None:
        if self.budget < 1:
            raise Refused(f"the budget must be at least 1 unit, got {self.budget}")
        if self.k < 1 or self.k_random < 1:
            raise Refused(f"k must be at least 1, got k={self.k}, k_random={self.k_random}")
        if not 0.0 <= self.p_freq <= 1.0:
            raise Refused(f"p_freq must be in [0, 1], got {self.p_freq}")
        if self.strongest_pool < 0:
            raise Refused(f"strongest_pool must be 0 (every unit) or more, got {self.strongest_pool}")
        if self.strongest_prior not in STRONGEST_PRIORS:
            raise Refused(f"strongest_prior must be one of {list(STRONGEST_PRIORS)}, got {self.strongest_prior!r}")
        if not 0.0 < self.strongest_keep <= 1.0:
            raise Refused(f"strongest_keep must be in (0, 1], got {self.strongest_keep}")
        for name in _AT_LEAST_ONE:
            if getattr(self, name) < 1:
                raise Refused(f"{name} must be at least 1, got {getattr(self, name)}")

    def to_json(self) -> dict[str, Any]:
        """The settings as documents and the experiment grid's keys hold them: the settings added after Table I's
        cells and the attack documents were committed (the strongest attack's) are left out where they hold their
        defaults, so those documents round-trip and the committed keys stay valid; a changed setting still counts."""
        defaults = AttackConfig()
        return {name: value for name, value in asdict(self).items()
                if name not in LATER_SETTINGS or value != getattr(defaults, name)}

    def to_key(self) -> dict[str, Any]:
        """The settings as the experiment grid keys its tasks and committed cells (``to_json``)."""
        return self.to_json()

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> AttackConfig:
        """The settings of an attack document (missing fields take their defaults); unknown keys are refused."""
        if not isinstance(data, Mapping):
            raise Refused(f"an attack's config must be an object, got {type(data).__name__}")
        unknown = set(data) - {f.name for f in fields(cls)}
        if unknown:
            raise Refused(f"unknown attack settings {sorted(unknown)}")
        return cls(**data)
