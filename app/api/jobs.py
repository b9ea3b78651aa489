"""Jobs: defense runs (BAT and the baselines), self-play training, long evaluations and experiment grids, run as
tasks of the task layer in worker processes (``app.jobs``); create, list, get, cancel, resume."""

from fastapi import APIRouter, HTTPException

from app.api.deps import RowId, ServiceDep
from app.models import ErrorPublic, EvaluationJobCreate, GridJobCreate, JobCreate, JobPublic, TrainJobCreate

router = APIRouter(prefix="/jobs", tags=["jobs"],
                   responses={503: {"model": ErrorPublic, "description": "no job manager runs"}})


def _manager(service):
    if service.jobs is None:
        raise HTTPException(503, "this server was started without a job manager")
    return service.jobs


@router.post("", response_model=JobPublic, status_code=201)
def create_job(body: JobCreate, service: ServiceDep):
    return _manager(service).create(body.model_dump())


@router.post("/evaluations", response_model=JobPublic, status_code=201)
def create_evaluation_job(body: EvaluationJobCreate, service: ServiceDep):
    """A long evaluation (up to ``max_job_games`` games per scenario); each scenario's result is stored as an
    evaluation with its replay, and listed in the job's metrics as it finishes."""
    return _manager(service).create_evaluation(body.model_dump())


@router.post("/train", response_model=JobPublic, status_code=201)
def create_train_job(body: TrainJobCreate, service: ServiceDep):
    """Train a self-play agent for a kitchen (a drawn or imported one too) with the shipped recipe; progress is
    updates done / planned, the metrics each update's score; cancel and resume like every job. Its agent is
    ``job-<id>:<layout>/sp-s<seed>``."""
    return _manager(service).create_train(body.model_dump())


@router.post("/grids", response_model=JobPublic, status_code=201)
def create_grid_job(body: GridJobCreate, service: ServiceDep):
    """An experiment grid of a shipped spec; its progress (tasks done / total, ETA) is the job's progress and
    metrics, and its report is written into the job's folder."""
    return _manager(service).create_grid(body.model_dump())


@router.get("", response_model=list[JobPublic])
def list_jobs(service: ServiceDep):
    return _manager(service).list()


@router.get("/{job_id}", response_model=JobPublic)
def get_job(job_id: RowId, service: ServiceDep):
    return _manager(service).get(job_id)


@router.post("/{job_id}/cancel", response_model=JobPublic)
def cancel_job(job_id: RowId, service: ServiceDep):
    return _manager(service).cancel(job_id)


@router.post("/{job_id}/resume", response_model=JobPublic)
def resume_job(job_id: RowId, service: ServiceDep):
    return _manager(service).resume(job_id)
