"""Layouts: the built-in kitchens."""

from fastapi import APIRouter

from app.api.deps import ServiceDep
from app.models import LayoutPublic
from app.service import layout_summary

router = APIRouter(prefix="/layouts", tags=["layouts"])


@router.get("", response_model=list[LayoutPublic])
def list_layouts(service: ServiceDep):
    return service.layouts()


@router.get("/{name}", response_model=LayoutPublic)
def get_layout(name: str, service: ServiceDep):
    service.layout(name)
    return layout_summary(name)
