"""Attacks beyond the first-order heatmap: any method's states (the strongest attack beside the paper's) and budget
curves (each method's score against the budget epsilon), computed from unit scores shared across budgets; cached."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from pydantic import BaseModel, Field

from app.api.deps import ServiceDep
from app.models import Strict
from app.service_attacks import CURVE_GAMES, CURVE_K, CURVE_K_RANDOM, CURVE_STEPS, STRONGEST
from core.attack.budget import DEFAULT_BUDGETS, MAX_BUDGET

router = APIRouter(prefix="/attacks", tags=["attacks"])


class MethodAttackCreate(Strict):
    agent: str = Field(max_length=200)
    method: str = Field(STRONGEST, max_length=40, description="a registered attack method (default: strongest)")
    budget: int | None = Field(None, ge=1, le=100, description="default: the dashboard's budget")
    k: int = Field(10, ge=1, le=50)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    trajectories: int = Field(20, ge=1, le=50)
    trajectory_steps: int | None = Field(None, ge=1, le=100_000, description="default 800 (or max_steps if lower)")


class MethodAttackPublic(BaseModel):
    agent: str
    layout: str
    method: str
    budget: int
    k: int
    seed: int
    trajectories: int
    trajectory_steps: int
    top_states: list[dict[str, Any]] = Field(description="the method's states, strongest first: {units}")
    race_scores: list[float] | None = Field(description="the strongest attack's race score of each state")
    no_state: str | None = None
    seconds: float
    cached: bool


class BudgetCurveCreate(Strict):
    """Which agent, methods and budgets, and the protocol (the dashboard's by default: 32 games x 400 steps per
    state, each ranked method's strongest state, 10 random states)."""

    agent: str = Field(max_length=200)
    budgets: list[int] = Field(list(DEFAULT_BUDGETS), min_length=1, max_length=MAX_BUDGET + 1)
    methods: list[str] | None = Field(None, max_length=10, description="default: first-order, exact, strongest, "
                                                                       "random (those registered)")
    games: int = Field(CURVE_GAMES, ge=1, le=10_000)
    steps: int = Field(CURVE_STEPS, ge=1, le=100_000)
    k: int = Field(CURVE_K, ge=1, le=50)
    k_random: int = Field(CURVE_K_RANDOM, ge=1, le=50)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    trajectories: int = Field(20, ge=1, le=50)
    trajectory_steps: int | None = Field(None, ge=1, le=100_000)


class BudgetCurvePublic(BaseModel):
    agent: str
    layout: str
    config: dict[str, Any] = Field(description="the protocol (core.attack.config.AttackConfig)")
    budgets: list[int]
    paper_budget: int
    clean: dict[str, float]
    curves: dict[str, list[dict[str, Any]]] = Field(
        description="method -> per budget: mean, se, states (unit lists, strongest first), per_state, seconds, "
                    "no_state")
    seconds: dict[str, float]
    cached: bool


@router.post("/states", response_model=MethodAttackPublic)
def method_states(body: MethodAttackCreate, service: ServiceDep):
    """The states of one attack method (the strongest attack by default) within the budget, strongest first."""
    return service.method_attack(body.agent, body.method, budget=body.budget, k=body.k, seed=body.seed,
                                 trajectories=body.trajectories, trajectory_steps=body.trajectory_steps)


@router.post("/budget-curve", response_model=BudgetCurvePublic)
def budget_curve(body: BudgetCurveCreate, service: ServiceDep):
    """Each method's score (mean +- s.e. over its states' games) at each budget epsilon, 0 being the clean start."""
    return service.budget_curve(body.agent, budgets=body.budgets, methods=body.methods, games=body.games,
                                steps=body.steps, k=body.k, k_random=body.k_random, seed=body.seed,
                                trajectories=body.trajectories, trajectory_steps=body.trajectory_steps)
