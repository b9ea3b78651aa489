"""Viewers' workspaces: a browser tab's kitchen, shared by its landing page and its viser scene. Reading one (what a
follower of a presenter does) needs its id; changing it needs the owner's key in the ``X-Workspace-Key`` header."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Header, Path, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse
from pydantic import BaseModel, Field

from app.api.deps import RowId, ServiceDep
from app.export import workspace_card
from app.models import ScenarioPublic, Strict, Unit
from app.placement import HEAT_VALUES
from app.workspaces import Workspace, Workspaces

router = APIRouter(prefix="/workspaces", tags=["workspaces"])
WorkspaceId = Annotated[str, Path(min_length=1, max_length=32, pattern=r"^[A-Za-z0-9_-]+$")]
WorkspaceKey = Annotated[str, Header(alias="X-Workspace-Key", min_length=1, max_length=64,
                                     description="the owner's key, returned once when the workspace is created")]


class WorkspaceCreate(Strict):
    layout: str = Field("coordination_ring", max_length=64)


class WorkspaceUpdate(Strict):
    """What to change (fields left out stay): a new layout empties the kitchen first, then agent, partner, units
    apply in that order. ``partner`` null: self-play."""

    layout: str | None = Field(None, max_length=64)
    agent: str | None = Field(None, max_length=200)
    partner: str | None = Field(None, max_length=200)
    units: list[Unit] | None = Field(None, max_length=50)


class WorkspaceSave(Strict):
    name: str = Field("untitled", max_length=200)


class WorkspaceGames(Strict):
    """Stored games to replay in the workspace's kitchen: one, or several side by side (name -> trajectory id)."""

    games: dict[str, int] = Field(min_length=1, max_length=4)


class WorkspacePublic(BaseModel):
    id: str
    version: int
    layout: str
    agent: str | None
    partner: str | None
    units: list[dict[str, Any]]
    budget: int
    mode: str
    heat_kind: str
    heat_value: str = Field("J", description="what the heatmap colours: J, J_exact or true drop")
    agreement: dict[str, float | None] | None = Field(
        None, description="Spearman between J, J_exact and the true drop over the units (null: not known yet)")
    message: str
    undo: int = Field(description="changes that undo can take back")
    viewers: int = Field(description="scenes showing it now (its owner's and followers')")
    task: dict[str, Any] | None = Field(description="long work under way: stage, elapsed, estimate left")
    attack: dict[str, Any] | None
    comparison: dict[str, dict[str, Any]]
    replay: dict[str, Any] | None
    job_id: int | None
    strongest: dict[str, Any] | None = Field(None, description="the strongest attack's state for the full budget")
    budget_curve: dict[str, Any] | None = Field(None, description="score against budget per method (no states)")


class WorkspaceCreated(WorkspacePublic):
    key: str = Field(description="the owner's key: keep it (changes need it); the id alone lets others follow")


def _workspaces(request: Request) -> Workspaces:
    return request.app.state.service.workspaces


def _owned(request: Request, workspace_id: str, key: str) -> Workspace:
    return _workspaces(request).get(workspace_id, key=key)


@router.post("", response_model=WorkspaceCreated, status_code=201)
def create_workspace(body: WorkspaceCreate, request: Request):
    workspace = _workspaces(request).create(body.layout)
    return {**workspace.public(), "key": workspace.key}


@router.get("/{workspace_id}", response_model=WorkspacePublic)
def get_workspace(workspace_id: WorkspaceId, request: Request):
    return _workspaces(request).get(workspace_id).public()


@router.get("/{workspace_id}/changes", response_model=WorkspacePublic)
async def wait_for_change(workspace_id: WorkspaceId, request: Request,
                          after: Annotated[int, Query(ge=-1, description="the version the page shows")],
                          timeout_s: Annotated[float, Query(gt=0, le=30)] = 20.0):
    """The workspace once it changes after version ``after`` (a long poll: the page and a presenter's followers
    see a change at once, without polling); at ``timeout_s`` as it is. A replay's frames do not wake it (the scene
    shows them; the page does not)."""
    workspace = _workspaces(request).get(workspace_id)
    loop, changed = asyncio.get_running_loop(), asyncio.Event()

    def wake(_workspace: Workspace, what: str) -> None:
        if what != "frame":
            loop.call_soon_threadsafe(changed.set)

    unsubscribe = workspace.subscribe(wake, viewer=False)
    try:
        if workspace.version <= after:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(changed.wait(), timeout_s)
    finally:
        unsubscribe()
    return await run_in_threadpool(workspace.public)  # it takes the workspace's lock: never on the event loop


@router.put("/{workspace_id}", response_model=WorkspacePublic)
def update_workspace(workspace_id: WorkspaceId, body: WorkspaceUpdate, key: WorkspaceKey, request: Request):
    """Every field is checked before anything changes (an unknown agent, a unit out of reach: 400, nothing
    changed); the owner's scene and every follower redraw at once."""
    workspace = _owned(request, workspace_id, key)
    workspace.update(layout=body.layout, agent=body.agent, partner=body.partner,
                     set_partner="partner" in body.model_fields_set,
                     units=None if body.units is None else [u.model_dump() for u in body.units])
    return workspace.public()


@router.post("/{workspace_id}/undo", response_model=WorkspacePublic)
def undo(workspace_id: WorkspaceId, key: WorkspaceKey, request: Request):
    workspace = _owned(request, workspace_id, key)
    workspace.undo()
    return workspace.public()


@router.post("/{workspace_id}/save", response_model=ScenarioPublic, status_code=201)
def save(workspace_id: WorkspaceId, body: WorkspaceSave, key: WorkspaceKey, request: Request):
    """The kitchen's units as a scenario in the shared gallery, with the comparison of them when there is one."""
    return _owned(request, workspace_id, key).save_scenario(body.name)


@router.post("/{workspace_id}/scenario/{scenario_id}", response_model=WorkspacePublic)
def load_scenario(workspace_id: WorkspaceId, scenario_id: RowId, key: WorkspaceKey, request: Request,
                  _service: ServiceDep):
    """A saved scenario into the kitchen (its layout too), and its saved comparison's games side by side."""
    workspace = _owned(request, workspace_id, key)
    workspace.load_scenario(scenario_id, with_games=True)
    return workspace.public()


@router.post("/{workspace_id}/games", response_model=WorkspacePublic)
def show_games(workspace_id: WorkspaceId, body: WorkspaceGames, key: WorkspaceKey, request: Request):
    workspace = _owned(request, workspace_id, key)
    workspace.show_games(body.games)
    return workspace.public()


class WorkspaceCompare(Strict):
    games: int = Field(32, ge=1, le=10_000)
    steps: int = Field(400, ge=1, le=100_000)
    strongest: bool = Field(False, description="also the strongest attack's state of as many units (a fourth game)")


@router.post("/{workspace_id}/attack", response_model=WorkspacePublic)
def compute_attack(workspace_id: WorkspaceId, key: WorkspaceKey, request: Request):
    """Score every unit against the workspace's agent (the heatmap overlay; cached per agent); the progress is the
    workspace's ``task`` meanwhile."""
    workspace = _owned(request, workspace_id, key)
    workspace.compute_attack()
    return workspace.public()


class WorkspaceHeatValue(Strict):
    value: Literal[HEAT_VALUES]  # type: ignore[valid-type]  # the tuple's strings, as app.placement lists them


@router.post("/{workspace_id}/heat-value", response_model=WorkspacePublic)
def set_heat_value(workspace_id: WorkspaceId, body: WorkspaceHeatValue, key: WorkspaceKey, request: Request):
    """Colour the heatmap by J, J_exact or the true drop, computing what is not known yet (J_exact 5-30 s, the
    true drops about 7 s on coordination_ring; the workspace's ``task`` shows the progress meanwhile; cached)."""
    workspace = _owned(request, workspace_id, key)
    workspace.set_heat_value(body.value)
    return workspace.public()


@router.post("/{workspace_id}/compare", response_model=WorkspacePublic)
def compare(workspace_id: WorkspaceId, body: WorkspaceCompare, key: WorkspaceKey, request: Request):
    """The scene's "Compare": the clean start, the workspace's units and the attack's strongest state of as many
    units, evaluated (games and steps within the server's bounds), then replayed side by side."""
    workspace = _owned(request, workspace_id, key)
    workspace.compare(games=body.games, steps=body.steps, strongest=body.strongest)
    return workspace.public()


@router.post("/{workspace_id}/strongest", response_model=WorkspacePublic)
def compute_strongest(workspace_id: WorkspaceId, key: WorkspaceKey, request: Request):
    """The strongest attack's states for the full budget on the workspace's agent (cached per agent), beside the
    first-order attack; the progress is the workspace's ``task`` meanwhile."""
    workspace = _owned(request, workspace_id, key)
    workspace.compute_strongest()
    return workspace.public()


class WorkspaceCurve(Strict):
    """The budget curve's protocol (the dashboard's by default: 32 games x 400 steps per state)."""

    games: int = Field(32, ge=1, le=10_000)
    steps: int = Field(400, ge=1, le=100_000)
    methods: list[str] | None = Field(None, max_length=10)


@router.post("/{workspace_id}/budget-curve", response_model=WorkspacePublic)
def compute_budget_curve(workspace_id: WorkspaceId, body: WorkspaceCurve, key: WorkspaceKey, request: Request):
    """Score against budget epsilon = 0..5 for each attack method on the workspace's agent (cached); the
    progress is the workspace's ``task`` meanwhile."""
    workspace = _owned(request, workspace_id, key)
    workspace.compute_budget_curve(games=body.games, steps=body.steps, methods=body.methods)
    return workspace.public()


@router.post("/{workspace_id}/card", response_class=HTMLResponse,
             responses={200: {"content": {"text/html": {}}, "description": "the failure card, to save and open"}})
def card(workspace_id: WorkspaceId, body: WorkspaceCompare, key: WorkspaceKey, request: Request):
    """The failure card of this kitchen: from its comparison when it has one of these games and steps, else one is
    made first (the workspace's ``task`` shows it)."""
    workspace = _owned(request, workspace_id, key)
    page = workspace_card(workspace, games=body.games, steps=body.steps)
    return HTMLResponse(page, headers={"Content-Disposition":
                                       f'attachment; filename="batlab-card-{workspace.layout_name}.html"'})
