"""Dashboard settings (pydantic-settings): every field can be set by an environment variable ``BATLAB_<NAME>``."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from core.agents.checkpoint import CHECKPOINT_ROOT
from core.attack.results import ATTACK_DOCUMENTS
from core.paths import user_root


class Settings(BaseSettings):
    """Where the dashboard listens, what it stores where, and the bounds it enforces on requests."""

    model_config = SettingsConfigDict(env_prefix="BATLAB_", extra="forbid")

    host: str = "127.0.0.1"
    """Interface both servers bind to (localhost unless told otherwise)."""
    api_port: int = Field(8000, ge=0, le=65535)
    """FastAPI (uvicorn) port; 0 picks a free one."""
    viser_port: int = Field(8080, ge=0, le=65535)
    """viser port; 0 picks a free one."""
    data_dir: Path = Field(default_factory=user_root)
    """The dashboard's own files: the SQLite database (by default), job folders, job-made agents, and the imported
    agents and kitchens the CLI shares (``$BATLAB_HOME``, by default ./var)."""
    database_url: str | None = None
    """SQLAlchemy URL; default ``sqlite:///<data_dir>/batlab.db``. A PostgreSQL URL works unchanged."""
    checkpoint_root: Path = CHECKPOINT_ROOT
    """The shipped agents."""
    attack_documents: Path = ATTACK_DOCUMENTS
    """The shipped agents' attack documents (``<layout>__<name>/attack.json``, written by scripts/attack_all.sh):
    the paper's baselines, the search attack and the ground truth, shown beside the live attack."""
    max_games: int = Field(200, ge=1)
    """Largest ``games`` an evaluation may ask for."""
    max_steps: int = Field(800, ge=1)
    """Largest ``steps`` an evaluation may ask for."""
    max_job_games: int = Field(1000, ge=1)
    """Largest ``games`` per scenario of an evaluation job (a worker process runs it, not a web thread)."""
    budget: int = Field(3, ge=1)
    """epsilon: the most unit perturbations a scenario may hold (the paper's default)."""
    max_concurrent_jobs: int = Field(1, ge=1)
    """Jobs run at once in worker processes; the rest wait in the queue."""
    job_poll_s: float = Field(0.5, gt=0)
    """How often the job dispatcher looks at the queue."""
    max_upload_bytes: int = Field(16 * 2**20, ge=1)
    """Largest agent file (ONNX or safetensors) the upload form accepts; larger uploads are refused unread."""
    max_train_steps: int = Field(4_000_000, ge=1)
    """Most environment steps of a "train a self-play agent" job (the shipped recipe's 4M; lower it for a demo)."""
    max_play_sessions: int = Field(4, ge=1)
    """Games people may play beside an agent at once ("play it yourself", app.play); further starts are refused."""
    spec_dir: Path | None = None
    """More experiment specs (``<name>.toml``) the dashboard may run as grid jobs, besides the shipped ones."""
    max_workspaces: int = Field(32, ge=1)
    """Viewers' workspaces (a kitchen each, in memory) held at once; a new viewer beyond it is refused."""
    workspace_idle_s: float = Field(1800.0, gt=0)
    """A workspace no browser has shown or changed for this long expires (its saved scenarios stay)."""
    start_viser: bool = True
    """Start the viser scene beside the API (tests of the API alone turn it off)."""
    token: str | None = Field(None, min_length=16)
    """The bearer token every API call and the scene must carry (app.access). Unset: none on loopback; off loopback
    one is generated at start and printed once, unless ``read_only``."""
    read_only: bool = False
    """Read-only demo mode: callers without the token may read, explore their own kitchen and run small evaluations,
    but not start jobs, upload, save or delete (app.access.READ_ONLY_ALLOWED); their evaluations are capped at
    ``read_only_max_games`` x ``read_only_max_steps``."""
    read_only_max_games: int = Field(32, ge=1)
    read_only_max_steps: int = Field(400, ge=1)
    cors_origins: list[str] = Field(default_factory=list)
    """Origins other pages may call the API from (CORS); none by default: the dashboard's own page needs none."""
    max_queued: int = Field(8, ge=1)
    """Evaluations, attacks and heatmaps queued or running at once behind the torch lock; a viewer's request beyond
    it is answered 429 "busy" with its position (app.queue)."""
    max_queued_per_viewer: int = Field(2, ge=1)
    """Of those, at most this many from one viewer (one client address)."""
    max_request_bytes: int = Field(20 * 2**20, ge=1024)
    """Largest request body accepted (an upload's multipart envelope included); larger ones are refused 413."""

    @model_validator(mode="after")
    def _read_only_bounds(self) -> Settings:
        """In read-only mode every evaluation (and a play session) is small: the read-only bounds cap the limits."""
        if self.read_only:
            self.max_games = min(self.max_games, self.read_only_max_games)
            self.max_steps = min(self.max_steps, self.read_only_max_steps)
            self.max_job_games = min(self.max_job_games, self.read_only_max_games)
        return self

    @property
    def resolved_database_url(self) -> str:
        return self.database_url or f"sqlite:///{(self.data_dir / 'batlab.db').resolve()}"
