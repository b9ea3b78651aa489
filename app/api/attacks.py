"""Attacks: every unit perturbation's first-order score J and the strongest start states (cached)."""

from fastapi import APIRouter

from app.api.deps import ServiceDep
from app.models import AttackCreate, AttackPublic

router = APIRouter(prefix="/attacks", tags=["attacks"])


@router.post("", response_model=AttackPublic)
def run_attack(body: AttackCreate, service: ServiceDep):
    return service.attack(body.agent, budget=body.budget, k=body.k, seed=body.seed, trajectories=body.trajectories,
                          trajectory_steps=body.trajectory_steps)
