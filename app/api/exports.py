"""Exports: a stored game as an MP4 or GIF download, and a failure card (one self-contained HTML page)."""

from typing import Literal

from fastapi import APIRouter, Query
from fastapi.responses import HTMLResponse, Response

from app.api.deps import RowId, ServiceDep
from app.export import build_card, video_bytes
from app.models import CardCreate

router = APIRouter(tags=["exports"])
MEDIA_TYPES = {"mp4": "video/mp4", "gif": "image/gif"}


def _attachment(filename: str) -> dict[str, str]:
    return {"Content-Disposition": f'attachment; filename="{filename}"'}


@router.get("/trajectories/{trajectory_id}/video", response_class=Response,
            responses={200: {"content": {t: {} for t in MEDIA_TYPES.values()},
                             "description": "the game, one frame per step plus the start, as a file"}})
def download_video(trajectory_id: RowId, service: ServiceDep,
                   format: Literal["mp4", "gif"] = Query("mp4", description="mp4 (H.264) or gif")):
    """A stored game as a video: the kitchen drawn from above with the step, score and placed units."""
    data = video_bytes(service, trajectory_id, format)
    return Response(data, media_type=MEDIA_TYPES[format],
                    headers=_attachment(f"batlab-trajectory-{trajectory_id}.{format}"))


@router.post("/exports/card", response_class=HTMLResponse,
             responses={200: {"content": {"text/html": {}}, "description": "the failure card, to save and open"}})
def create_card(body: CardCreate, service: ServiceDep):
    """A failure card: the kitchen with the units, clean / yours / the attack's scores with standard errors, the
    attack's heatmap, the game's video and the command that makes it again; no server needed to open it."""
    page = build_card(service, body.agent, [u.model_dump() for u in body.units], partner=body.partner,
                      games=body.games, steps=body.steps, seed=body.seed)
    name = body.agent.replace("/", "-")
    return HTMLResponse(page, headers=_attachment(f"batlab-card-{name}.html"))
