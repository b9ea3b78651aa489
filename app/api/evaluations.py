"""Evaluations: an agent played from a scenario (batched games, mean +- s.e.), with game 0 kept for replay."""

from fastapi import APIRouter

from app.api.deps import OptionalRowId, RowId, ServiceDep
from app.models import EvaluationCreate, EvaluationPublic

router = APIRouter(prefix="/evaluations", tags=["evaluations"])


@router.post("", response_model=EvaluationPublic, status_code=201)
def create_evaluation(body: EvaluationCreate, service: ServiceDep):
    units = None if body.units is None else [u.model_dump() for u in body.units]
    return service.evaluate(body.agent, scenario_id=body.scenario_id, units=units, games=body.games,
                            steps=body.steps, seed=body.seed, greedy=body.greedy, partner=body.partner)


@router.get("", response_model=list[EvaluationPublic])
def list_evaluations(service: ServiceDep, scenario_id: OptionalRowId = None, agent: str | None = None):
    return service.evaluations(scenario_id=scenario_id, agent=agent)


@router.get("/{evaluation_id}", response_model=EvaluationPublic)
def get_evaluation(evaluation_id: RowId, service: ServiceDep):
    return service.evaluation(evaluation_id)
