"""Scenarios: a layout and the unit perturbations of its start state; export and import as JSON."""

from typing import Literal

from fastapi import APIRouter, Response
from pydantic import Field

from app.api.deps import RowId, ServiceDep
from app.models import ScenarioCreate, ScenarioPublic, ScenarioUpdate, Strict, Unit

router = APIRouter(prefix="/scenarios", tags=["scenarios"])
EXPORT_VERSION = 1


class ScenarioExport(Strict):
    """The portable form of a scenario (what export writes and import reads)."""

    batlab_scenario: Literal[1] = EXPORT_VERSION
    layout: str = Field(max_length=64)
    name: str = Field("", max_length=200)
    units: list[Unit] = Field(default_factory=list, max_length=50)


def _units(units: list[Unit]) -> list[dict]:
    return [u.model_dump() for u in units]


@router.post("", response_model=ScenarioPublic, status_code=201)
def create_scenario(body: ScenarioCreate, service: ServiceDep):
    return service.create_scenario(body.layout, _units(body.units), name=body.name)


@router.get("", response_model=list[ScenarioPublic])
def list_scenarios(service: ServiceDep, layout: str | None = None):
    return service.scenarios(layout=layout)


@router.post("/import", response_model=ScenarioPublic, status_code=201)
def import_scenario(body: ScenarioExport, service: ServiceDep):
    return service.create_scenario(body.layout, _units(body.units), name=body.name, source="import")


@router.get("/{scenario_id}", response_model=ScenarioPublic)
def get_scenario(scenario_id: RowId, service: ServiceDep):
    return service.scenario(scenario_id)


@router.put("/{scenario_id}", response_model=ScenarioPublic)
def update_scenario(scenario_id: RowId, body: ScenarioUpdate, service: ServiceDep):
    return service.update_scenario(scenario_id, _units(body.units), name=body.name)


@router.delete("/{scenario_id}", status_code=204)
def delete_scenario(scenario_id: RowId, service: ServiceDep):
    service.delete_scenario(scenario_id)
    return Response(status_code=204)


@router.get("/{scenario_id}/export", response_model=ScenarioExport)
def export_scenario(scenario_id: RowId, service: ServiceDep):
    scenario = service.scenario(scenario_id)
    return ScenarioExport(layout=scenario["layout"], name=scenario["name"],
                          units=[Unit(**u) for u in scenario["units"]])
