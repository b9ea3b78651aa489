"""``create_app(settings) -> FastAPI``: the REST API, the landing page, plotly.js and the API docs (Swagger UI and ReDoc
with their assets served locally, so they work offline), on one application service."""

from __future__ import annotations

import errno
import logging
from contextlib import asynccontextmanager
from pathlib import Path

import plotly
from fastapi import FastAPI, Request
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline
from pydantic import BaseModel
from sqlalchemy.exc import OperationalError

from app.access import AccessMiddleware, BodyTooLarge, decide_access
from app.api import api_router
from app.db import CorruptRow
from app.queue import Busy
from app.service import AppService, NotFound
from app.settings import Settings
from app.strict_json import StrictJSONMiddleware
from app.workspaces import NotOwner, Workspaces
from core.errors import Refused

LOG = logging.getLogger("batlab.api")

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"
PLOTLY_JS = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"


class ConfigPublic(BaseModel):
    viser_url: str | None
    read_only: bool
    budget: int
    max_games: int
    max_steps: int
    max_upload_bytes: int
    max_train_steps: int


def _bug(request: Request, error: Exception) -> JSONResponse:
    """Anything else is a bug, not the client's doing: logged with its traceback, answered 500 without details."""
    LOG.error("%s %s failed", request.method, request.url.path, exc_info=error)
    return JSONResponse({"detail": f"internal error ({type(error).__name__}); it is logged"}, status_code=500)


def _storage(request: Request, error: OSError) -> JSONResponse:
    if error.errno in (errno.ENOSPC, errno.EDQUOT):  # a full disk: the write failed cleanly, say so
        return JSONResponse({"detail": f"the server's disk is full: {error}"}, status_code=507)
    return _bug(request, error)


def _database(request: Request, error: OperationalError) -> JSONResponse:
    if "full" in str(error.orig):  # SQLite's "database or disk is full": the transaction was rolled back
        return JSONResponse({"detail": "the server's disk is full: the database could not store this; nothing was "
                                       "changed"}, status_code=507)
    return _bug(request, error)


def _busy(_request: Request, error: Busy) -> JSONResponse:
    return JSONResponse({"detail": str(error), "position": error.position}, status_code=429,
                        headers={"Retry-After": str(error.retry_after_s)})


ERROR_STATUS = {NotFound: 404, Refused: 400, BodyTooLarge: 413, CorruptRow: 409, NotOwner: 403}
"""The errors answered with their message and a status; ``add_error_answers`` adds the ones with more to say."""


def add_error_answers(app: FastAPI) -> None:
    """Every error a route can raise, answered: the user's (4xx, with the reason), a full disk (507), a busy queue
    (429 with the position) and, for anything else, a logged 500."""
    def answer(status: int):
        async def handler(_request: Request, error: Exception) -> JSONResponse:
            return JSONResponse({"detail": str(error)}, status_code=status)
        return handler

    for error_type, status in ERROR_STATUS.items():
        app.add_exception_handler(error_type, answer(status))
    for error_type, handler in ((Busy, _busy), (OSError, _storage), (OperationalError, _database), (Exception, _bug)):
        async def wrapped(request: Request, error: Exception, handler=handler) -> JSONResponse:
            return handler(request, error)
        app.add_exception_handler(error_type, wrapped)


def create_app(settings: Settings | None = None, *, service: AppService | None = None, jobs: bool = True) -> FastAPI:
    """The FastAPI app. ``service`` is shared with the viser scene when ``batlab serve`` runs both; ``jobs=False``
    runs no job dispatcher (job routes answer 503)."""
    settings = settings or Settings()
    service = service or AppService(settings)
    if jobs and service.jobs is None:
        from app.jobs import JobManager

        JobManager(service)
    if service.workspaces is None:
        Workspaces(service, limit=settings.max_workspaces, idle_s=settings.workspace_idle_s)

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        yield
        if service.jobs is not None:
            service.jobs.shutdown()

    # FastAPIOffline: FastAPI whose /docs and /redoc load Swagger UI and ReDoc from its bundled files, not a CDN
    app = FastAPIOffline(title="batlab", version="0.1.0", lifespan=lifespan, static_url="/static-docs",
                         description="Environmental-state attacks and the BAT defense for Overcooked agents.")
    app.add_middleware(StrictJSONMiddleware)  # NaN/Infinity in a JSON body: 400 naming where, before any route
    access = decide_access(settings.host, token=settings.token, read_only=settings.read_only)
    app.add_middleware(AccessMiddleware, access=access, max_request_bytes=settings.max_request_bytes)
    if settings.cors_origins:  # closed unless origins are named; outermost, so a preflight needs no token
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"],
                           allow_headers=["Authorization", "Content-Type", "X-Workspace-Key"])
    app.state.access = service.access = access
    app.state.service = service
    app.state.viser_url = None

    add_error_answers(app)
    app.include_router(api_router)

    @app.get("/api/config", response_model=ConfigPublic, tags=["config"])
    def config():
        return ConfigPublic(viser_url=app.state.viser_url, read_only=access.read_only, budget=settings.budget,
                            max_games=settings.max_games, max_steps=settings.max_steps,
                            max_upload_bytes=settings.max_upload_bytes, max_train_steps=settings.max_train_steps)

    @app.get("/", include_in_schema=False)
    def index():
        return FileResponse(STATIC_DIR / "index.html")

    @app.get("/static/plotly.min.js", include_in_schema=False)
    def plotly_js():
        return FileResponse(PLOTLY_JS, media_type="application/javascript")

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    return app
