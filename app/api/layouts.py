"""Layouts: the built-in kitchens and the user's own, uploaded as overcooked_ai ``.layout`` files or drawn in the
grid editor (checked as drawn: ``validate`` lists every problem)."""

from fastapi import APIRouter

from app.api.deps import ServiceDep
from app.models import KitchenCreate, KitchenGrid, KitchenProblems, LayoutImport, LayoutPublic
from app.service import layout_summary
from core.sim.kitchen_check import grid_problems

router = APIRouter(prefix="/layouts", tags=["layouts"])


@router.get("", response_model=list[LayoutPublic])
def list_layouts(service: ServiceDep):
    return service.layouts()


@router.post("/validate", response_model=KitchenProblems)
def validate_kitchen(body: KitchenGrid):
    """Every problem of a drawn grid (grid rules, stations no chef can reach, chefs who can reach nothing, no way
    to deliver); ``ok`` when there is none. Stores nothing: the editor calls it as the user draws."""
    problems = grid_problems(body.rows)
    return KitchenProblems(ok=not problems, problems=problems)


@router.post("", response_model=LayoutPublic, status_code=201)
def create_kitchen(body: KitchenCreate, service: ServiceDep):
    """Save a drawn kitchen under ``name``: refused (400) with every problem, or usable at once everywhere."""
    return service.save_kitchen(body.name, body.rows)


@router.post("/import", response_model=LayoutPublic, status_code=201)
def import_layout(body: LayoutImport, service: ServiceDep):
    """Import an overcooked_ai ``.layout`` file's text (read without eval) as kitchen ``name`` (default: the file's
    stem)."""
    return service.import_layout(body.text, name=body.name, filename=body.filename)


@router.get("/{name}", response_model=LayoutPublic)
def get_layout(name: str, service: ServiceDep):
    service.layout(name)
    return layout_summary(name)
