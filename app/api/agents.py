"""Agents: shipped checkpoints and the agents finished jobs made."""

from typing import Any

from fastapi import APIRouter

from app.api.deps import ServiceDep
from app.models import AgentPublic

router = APIRouter(prefix="/agents", tags=["agents"])


@router.get("", response_model=list[AgentPublic])
def list_agents(service: ServiceDep, layout: str | None = None):
    if layout is not None:
        service.layout(layout)
    return service.agents(layout=layout)


@router.get("/{agent_id:path}", response_model=dict[str, Any])
def get_agent(agent_id: str, service: ServiceDep):
    """The agent's sidecar: layout, algorithm, seed, steps, training arguments, evaluated score."""
    return service.agent(agent_id)
