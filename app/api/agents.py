"""Agents: shipped checkpoints and the agents finished jobs made."""

from typing import Any

from fastapi import APIRouter, Response

from app.api.deps import ServiceDep
from app.models import AgentPublic

router = APIRouter(prefix="/agents", tags=["agents"])


@router.get("", response_model=list[AgentPublic])
async def list_agents(service: ServiceDep, layout: str | None = None):
    """Every agent, or those of one layout. Answered on the event loop from the service's cached listing (about a
    millisecond), serialised directly: the list is already in the response model's shape."""
    if layout is not None:
        service.layout(layout)
    return Response(service.agents_json(layout=layout), media_type="application/json")


@router.get("/{agent_id:path}", response_model=dict[str, Any])
def get_agent(agent_id: str, service: ServiceDep):
    """The agent's sidecar: layout, algorithm, seed, steps, training arguments, evaluated score."""
    return service.agent(agent_id)
