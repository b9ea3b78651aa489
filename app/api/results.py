"""Published results: the shipped agents' attack documents (scripts/attack_all.sh), for the dashboard to show the
paper's baselines, the search attack and the ground truth beside the live attack."""

from typing import Any

from fastapi import APIRouter

from app.api.deps import ServiceDep

router = APIRouter(prefix="/results", tags=["results"])


@router.get("/attacks", response_model=list[dict[str, Any]])
def list_published_attacks(service: ServiceDep):
    """Every shipped agent's published attack: each method's mean +- s.e. (no start states)."""
    return service.published_attacks()


@router.get("/attacks/{agent_id:path}", response_model=dict[str, Any])
def get_published_attack(agent_id: str, service: ServiceDep):
    """One shipped agent's published attack, with every method's start states and each state's own score."""
    return service.published_attack(agent_id)
