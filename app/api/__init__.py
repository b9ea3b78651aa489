"""The REST API: one router per resource, gathered by ``api_router``."""

from fastapi import APIRouter

from app.api import agents, attacks, evaluations, jobs, layouts, scenarios, trajectories

api_router = APIRouter(prefix="/api")
for module in (layouts, agents, scenarios, evaluations, attacks, trajectories, jobs):
    api_router.include_router(module.router)
