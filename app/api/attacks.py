"""Attacks: every unit perturbation's first-order score J and the strongest start states (cached)."""

from fastapi import APIRouter

from app.api.deps import ServiceDep
from app.models import AttackCached, AttackCreate, AttackPublic

router = APIRouter(prefix="/attacks", tags=["attacks"])


@router.post("", response_model=AttackPublic)
def run_attack(body: AttackCreate, service: ServiceDep):
    return service.attack(body.agent, budget=body.budget, k=body.k, seed=body.seed, trajectories=body.trajectories,
                          trajectory_steps=body.trajectory_steps)


@router.get("", response_model=list[AttackCached])
def list_attacks(service: ServiceDep, agent: str | None = None):
    """The attacks computed so far (answered from the cache by POST)."""
    return service.cached_attacks(agent=agent)
