"""Trajectories: stored games, frame by frame, for replay; out and in as overcooked_ai trajectory JSON."""

from typing import Any

from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool

from app.api.deps import RowId, ServiceDep
from app.models import TrajectoryPublic
from core.errors import Refused
from core.sim.trajectory_files import MAX_TRAJECTORY_BYTES

router = APIRouter(prefix="/trajectories", tags=["trajectories"])

_JSON_BODY = {"requestBody": {"required": True, "content": {"application/json": {"schema": {
    "type": "object", "description": "an overcooked_ai trajectory (ep_states, ep_actions, ep_rewards, mdp_params, "
                                     f"...), at most {MAX_TRAJECTORY_BYTES} bytes"}}}}}


@router.post("/import", response_model=TrajectoryPublic, status_code=201, openapi_extra=_JSON_BODY)
async def import_trajectory(request: Request, service: ServiceDep,
                            episode: int | None = Query(None, ge=0, le=1_000_000)):
    """Store an overcooked_ai trajectory for replay (its kitchen must be a batlab layout; the game is replayed
    with old dynamics and refused unless it matches). A file with several episodes needs ``episode``."""
    body = bytearray()
    async for chunk in request.stream():  # refuse an oversized body without reading all of it
        body += chunk
        if len(body) > MAX_TRAJECTORY_BYTES:
            raise Refused(f"the trajectory is over {MAX_TRAJECTORY_BYTES} bytes")
    return await run_in_threadpool(service.import_trajectory, bytes(body), episode=episode)


@router.get("/{trajectory_id}", response_model=TrajectoryPublic)
def get_trajectory(trajectory_id: RowId, service: ServiceDep):
    return service.trajectory(trajectory_id)


@router.get("/{trajectory_id}/frames", response_model=list[dict[str, Any]])
def get_frames(trajectory_id: RowId, service: ServiceDep, start: int = Query(0, ge=0, le=1_000_000),
               stop: int | None = Query(None, ge=1, le=1_000_000)):
    """Frame t is the state before step t (frame ``steps`` is the end), with the score so far."""
    return service.frames(trajectory_id, start=start, stop=stop)


@router.get("/{trajectory_id}/overcooked", response_model=dict[str, Any])
def download_overcooked(trajectory_id: RowId, service: ServiceDep):
    """The game as an overcooked_ai trajectory JSON file (what its StateVisualizer and AgentEvaluator read)."""
    document = service.trajectory_overcooked(trajectory_id)
    filename = f"batlab-trajectory-{trajectory_id}.json"
    return JSONResponse(document, headers={"Content-Disposition": f'attachment; filename="{filename}"'})
