"""Attacks: every unit perturbation's first-order score J (and J_exact), the strongest start states, and every unit's
true score drop by simulation (each cached)."""

from fastapi import APIRouter

from app.api.deps import ServiceDep
from app.models import AttackCached, AttackCreate, AttackPublic, TrueDropsCreate, TrueDropsPublic

router = APIRouter(prefix="/attacks", tags=["attacks"])


@router.post("", response_model=AttackPublic)
def run_attack(body: AttackCreate, service: ServiceDep):
    return service.attack(body.agent, budget=body.budget, k=body.k, seed=body.seed, trajectories=body.trajectories,
                          trajectory_steps=body.trajectory_steps, exact=body.exact)


@router.post("/true-drops", response_model=TrueDropsPublic)
def true_drops(body: TrueDropsCreate, service: ServiceDep):
    """Every unit's true drop (clean score minus the score from the start with the unit; 16 x 800 paired games by
    default, about 7 s on coordination_ring) with its paired s.e.; answered from the cache when measured before."""
    return service.true_drops(body.agent, units=[u.model_dump() for u in body.units], games=body.games,
                              steps=body.steps, seed=body.seed)


@router.get("", response_model=list[AttackCached])
def list_attacks(service: ServiceDep, agent: str | None = None):
    """The attacks computed so far (answered from the cache by POST)."""
    return service.cached_attacks(agent=agent)
