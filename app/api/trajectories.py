"""Trajectories: stored games, frame by frame, for replay."""

from typing import Any

from fastapi import APIRouter, Query

from app.api.deps import RowId, ServiceDep
from app.models import TrajectoryPublic

router = APIRouter(prefix="/trajectories", tags=["trajectories"])


@router.get("/{trajectory_id}", response_model=TrajectoryPublic)
def get_trajectory(trajectory_id: RowId, service: ServiceDep):
    return service.trajectory(trajectory_id)


@router.get("/{trajectory_id}/frames", response_model=list[dict[str, Any]])
def get_frames(trajectory_id: RowId, service: ServiceDep, start: int = Query(0, ge=0, le=1_000_000),
               stop: int | None = Query(None, ge=1, le=1_000_000)):
    """Frame t is the state before step t (frame ``steps`` is the end), with the score so far."""
    return service.frames(trajectory_id, start=start, stop=stop)
