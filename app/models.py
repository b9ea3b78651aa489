"""Request and response models of the REST API (pydantic); requests are separate from what is returned."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ErrorPublic(BaseModel):
    detail: str


class Unit(Strict):
    """One unit perturbation: an onion or a dish on a reachable empty counter, or 1-3 onions in an empty pot."""

    kind: Literal["onion", "dish", "pot_onions"]
    x: int = Field(ge=0, le=100)
    y: int = Field(ge=0, le=100)
    count: int = Field(1, ge=1, le=3, description="onions for pot_onions; 1 for onion and dish")


class LayoutPublic(BaseModel):
    name: str
    width: int
    height: int
    paper: bool
    rows: list[str]
    pots: list[list[int]]
    reachable_counters: list[list[int]]
    reachable_pots: list[list[int]]
    units: int
    provenance: str
    builtin: bool = True
    """False for the user's own kitchens (imported or drawn)."""


MAX_KITCHEN_SIDE = 20
"""Largest width and height of a drawn kitchen (the editor's bound; training and attacks scale with the cells)."""
KitchenRow = Annotated[str, Field(max_length=MAX_KITCHEN_SIDE)]


class KitchenGrid(Strict):
    """A kitchen grid as drawn: one string per row, overcooked_ai's symbols (X O D P S 1 2 and space)."""

    rows: list[KitchenRow] = Field(max_length=MAX_KITCHEN_SIDE)


class KitchenCreate(KitchenGrid):
    name: str = Field(max_length=64, description="lowercase letters, digits and underscores")


class KitchenProblems(BaseModel):
    ok: bool
    problems: list[str]


class LayoutImport(Strict):
    """An overcooked_ai ``.layout`` file's text; the kitchen's name (default: the file's stem)."""

    text: str = Field(max_length=64 * 1024)
    name: str | None = Field(None, max_length=64)
    filename: str | None = Field(None, max_length=200)


class AgentPublic(BaseModel):
    id: str
    layout: str | None
    algorithm: str | None
    seed: int | None
    steps: int | None
    source: str
    format: str = "batlab"
    """batlab (our network's safetensors) or onnx (an imported graph, converted to torch)."""
    partner_checkpoint: bool
    parent: str | None = None
    evaluation: dict[str, Any] | None = None
    error: str | None = None


class ScenarioCreate(Strict):
    layout: str = Field(max_length=64)
    units: list[Unit] = Field(default_factory=list, max_length=50)
    name: str = Field("", max_length=200)


class ScenarioUpdate(Strict):
    units: list[Unit] = Field(max_length=50)
    name: str | None = Field(None, max_length=200)


class ScenarioPublic(BaseModel):
    id: int
    name: str
    layout: str
    units: list[dict[str, Any]]
    source: str
    budget: int
    comparison: dict[str, int] | None = Field(
        None, description="the comparison saved with it: evaluation ids of the clean, your and the attack's start")
    created: str
    state: dict[str, Any] = Field(description="the start state in overcooked_ai's OvercookedState.to_dict() format")


class EvaluationCreate(Strict):
    agent: str = Field(max_length=200)
    scenario_id: int | None = Field(None, ge=1, le=2**62)
    units: list[Unit] | None = Field(None, max_length=50, description="explicit units instead of a scenario")
    games: int = Field(32, ge=1, le=10_000)
    steps: int = Field(400, ge=1, le=100_000)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    greedy: bool = False
    partner: str | None = Field(None, max_length=200,
                                description="an agent of the same layout: cross-play, the agent on chef 0 in even "
                                            "games and chef 1 in odd ones (null: self-play)")


class EvaluationPublic(BaseModel):
    id: int
    agent: str
    partner: str | None
    layout: str
    scenario_id: int | None
    units: list[dict[str, Any]]
    games: int
    steps: int
    seed: int
    greedy: bool
    mean: float
    se: float
    seconds: float
    trajectory_id: int | None
    created: str


class AttackCreate(Strict):
    agent: str = Field(max_length=200)
    budget: int | None = Field(None, ge=1, le=100)
    k: int = Field(10, ge=1, le=50)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    trajectories: int = Field(20, ge=1, le=50)
    trajectory_steps: int | None = Field(None, ge=1, le=100_000, description="default 800 (or max_steps if lower)")
    exact: bool = Field(False, description="also J_exact of every unit (equation 3 unlinearised; 5-30 s more)")


class AttackUnit(BaseModel):
    kind: str
    x: int
    y: int
    count: int
    j: float
    frequency: float
    filtered: bool
    j_exact: float | None = None


class AttackState(BaseModel):
    units: list[dict[str, Any]]
    summed_j: float


class AttackSettingsPublic(BaseModel):
    """Which agent was attacked, and how: the key of the attack cache."""

    agent: str
    layout: str
    budget: int
    k: int
    seed: int
    trajectories: int
    trajectory_steps: int


class AttackPublic(AttackSettingsPublic):
    p_freq: float
    clean_trajectory_score: float
    units: list[AttackUnit]
    top_states: list[AttackState]
    combination: str
    seconds: float
    cached: bool


class TrueDropsCreate(Strict):
    """Every unit's true drop from the agent's standard start, or from the start with ``units`` placed."""

    agent: str = Field(max_length=200)
    units: list[Unit] = Field(default_factory=list, max_length=50, description="the start's placed units")
    games: int | None = Field(None, ge=1, le=10_000, description="paired games per start; default 16 (or max_games "
                              "if lower)")
    steps: int | None = Field(None, ge=1, le=100_000, description="default 800 (or max_steps if lower)")
    seed: int = Field(0, ge=0, le=2**31 - 1)


class TrueDropUnit(BaseModel):
    kind: str
    x: int
    y: int
    count: int
    true_drop: float = Field(description="clean score minus the score from the start with this unit")
    true_drop_se: float = Field(description="its standard error, paired over the games")


class TrueDropsPublic(BaseModel):
    agent: str
    layout: str
    start_units: list[dict[str, Any]]
    games: int
    steps: int
    seed: int
    paired: bool
    clean: dict[str, float]
    units: list[TrueDropUnit]
    seconds: float
    cached: bool


class AttackCached(AttackSettingsPublic):
    seconds: float
    created: str


class TrajectoryPublic(BaseModel):
    id: int
    agent: str
    partner: str | None = Field(description="chef 1's agent when the game was cross-play (the agent is chef 0)")
    layout: str
    units: list[dict[str, Any]]
    seed: int
    steps: int
    total: int
    score_so_far: list[int]


class CardCreate(Strict):
    """A failure card: the agent, your units, and how the three scores are measured (bounded by the dashboard's
    max_games and max_steps)."""

    agent: str = Field(max_length=200)
    units: list[Unit] = Field(default_factory=list, max_length=50)
    partner: str | None = Field(None, max_length=200, description="an agent of the same layout (null: self-play)")
    games: int = Field(32, ge=1, le=10_000)
    steps: int = Field(400, ge=1, le=100_000)
    seed: int = Field(0, ge=0, le=2**31 - 1)


class JobCreate(Strict):
    method: Literal["bat", "extra", "divstart", "radial"]
    agent: str = Field(max_length=200)
    steps: int | None = Field(None, ge=1, le=100_000_000,
                              description="PPO steps (default: bat: its recipe's; the others: 1,000,000)")
    recipe: str | None = Field(
        None, max_length=32, description="BAT's recipe, paper (the default) or fast: its fine-tune steps and "
        "kick-start stopping rule, for the settings not given here (core.defense.config.BAT_RECIPES)")
    attack_states: int = Field(5, ge=0, le=50)
    random_states: int = Field(5, ge=0, le=50)
    kickstart: dict[str, Any] = Field(default_factory=dict, description="KickstartConfig overrides")
    attack: dict[str, Any] = Field(default_factory=dict, description="AttackConfig overrides")
    ppo: dict[str, Any] = Field(default_factory=dict, description="PPOConfig overrides")
    eval_games: int = Field(100, ge=1, le=1000)
    eval_steps: int = Field(800, ge=1, le=10_000)
    seed: int = Field(0, ge=0, le=2**31 - 1)


class EvaluationJobCreate(Strict):
    """A long evaluation run as a job: the agent on each scenario (the clean start when none)."""

    agent: str = Field(max_length=200)
    scenario_ids: list[Annotated[int, Field(ge=1, le=2**62)]] = Field(default_factory=list, max_length=100)
    games: int = Field(100, ge=1, le=100_000)
    steps: int = Field(800, ge=1, le=100_000)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    partner: str | None = Field(None, max_length=200, description="cross-play with this agent (null: self-play)")


class TrainJobCreate(Strict):
    """A self-play agent trained for a kitchen with the shipped recipe (``[train]`` of the queue spec)."""

    layout: str = Field(max_length=64)
    steps: int | None = Field(None, ge=1, le=100_000_000,
                              description="environment steps (default: the recipe's, capped at max_train_steps)")
    seed: int = Field(0, ge=0, le=2**31 - 1)
    ppo: dict[str, Any] = Field(default_factory=dict, description="PPOConfig overrides of the recipe")
    eval_games: int = Field(100, ge=1, le=1000)
    eval_steps: int = Field(800, ge=1, le=10_000)


class GridJobCreate(Strict):
    """An experiment grid (``batlab reproduce --spec``) run as a job."""

    spec: str = Field(max_length=64, description="a spec by name: laptop, paper, or one of the server's spec_dir")


class JobPublic(BaseModel):
    id: int
    kind: str
    spec: dict[str, Any]
    status: str
    progress: float
    stage: str
    metrics: list[dict[str, Any]]
    log: str
    error: str | None
    result_agent: str | None
    result: dict[str, Any] | None
    created: str
    started: str | None
    finished: str | None
