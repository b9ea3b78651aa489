"""The REST API: one router per resource, gathered by ``api_router``.

Errors: a request that does not match its schema gets FastAPI's 422; a well-formed request that names something that
does not exist gets 404, and one that the domain refuses (an unreachable counter, an over-budget scenario, games
above the limit) gets 400, and so does a JSON body holding NaN or Infinity, which JSON has not (``app.strict_json``);
all with ``{"detail": "<what is wrong>"}``.
"""

from fastapi import APIRouter

from app.api import (
    agents,
    attack_variants,
    attacks,
    evaluations,
    exports,
    jobs,
    layouts,
    play,
    results,
    scenarios,
    trajectories,
    workspaces,
)
from app.models import ErrorPublic

ERRORS = {400: {"model": ErrorPublic, "description": "refused: the detail names the problem"},
          404: {"model": ErrorPublic, "description": "no such resource"}}
api_router = APIRouter(prefix="/api", responses=ERRORS)
for module in (layouts, agents, scenarios, evaluations, attacks, results, trajectories, jobs, play, workspaces, exports):
    api_router.include_router(module.router)
api_router.include_router(attack_variants.router)
