"""Background jobs: defense runs (BAT, Extra, Diversified Start, RADIAL) in worker processes, never in web threads.

The web process inserts a job row (``queued``); a dispatcher thread starts at most ``max_concurrent_jobs`` worker
processes (``spawn``), each running ``core.defense.jobs.run`` in the job's own folder and writing its progress,
metrics and log into the job row. Cancelling sets ``cancelling``; the worker polls its row and stops at the next
update, leaving a resumable folder (``cancelled``). A service restart marks the jobs that were running as
``interrupted``; ``resume`` queues them again and ``run`` continues from their last checkpoint. A finished job's agent
is ``job-<id>:<layout>/<name>`` everywhere agents are listed.
"""

from __future__ import annotations

import json
import multiprocessing
import threading
import time
import traceback
from dataclasses import fields
from pathlib import Path
from typing import Any

from sqlalchemy import select

from app.db import JobRow, make_engine, make_sessionmaker, utcnow
from app.service import get_row

ACTIVE = ("queued", "running", "cancelling")
RESUMABLE = ("cancelled", "interrupted", "failed")
METRIC_KEYS = ("update", "global_step", "charts/episode_score", "losses/value", "losses/entropy", "epoch",
               "train_loss", "val_loss")


def build_spec(data: dict[str, Any]):
    """A ``DefenseSpec`` from a job's JSON spec; ``ValueError`` naming an unknown or bad field."""
    from core.attack.engine import AttackConfig
    from core.defense.jobs import DefenseSpec
    from core.defense.kickstart import KickstartConfig

    data = dict(data)
    nested = {"kickstart": KickstartConfig, "attack": AttackConfig}
    for name, cls in nested.items():
        values = data.get(name) or {}
        unknown = set(values) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown {name} settings {sorted(unknown)}")
        data[name] = cls(**values)
    unknown = set(data) - {f.name for f in fields(DefenseSpec)}
    if unknown:
        raise ValueError(f"unknown job settings {sorted(unknown)}")
    spec = DefenseSpec(**data)
    spec.validate()
    return spec


def job_dir(data_dir: Path, job_id: int) -> Path:
    return data_dir / "jobs" / str(job_id)


def _progress_fraction(event: dict[str, Any], spec) -> float:
    """Overall progress: for BAT the kick-start is the first 30%, the fine-tune the rest."""
    kick = 0.3 if spec.method == "bat" else 0.0
    if event.get("stage") == "kickstart":
        return kick * event["epoch"] / max(event["epochs"], 1)
    if event.get("stage") == "finetune":
        return kick + (1 - kick) * event["update"] / max(event["total_updates"], 1)
    if event.get("stage") == "done":
        return 1.0
    return -1.0


def worker_main(job_id: int, database_url: str, data_dir: str, checkpoint_root: str) -> None:
    """Entry point of a worker process: run job ``job_id`` to its end, cancellation or failure."""
    import torch

    from core.defense.jobs import CancelToken, JobCancelled, run

    torch.set_num_threads(1)
    sessions = make_sessionmaker(make_engine(database_url))
    with sessions() as session:
        spec_data = session.get(JobRow, job_id).spec
        parent = spec_data["agent"]
    root = Path(checkpoint_root)
    if parent.startswith("job-"):  # a job-made parent lives in its own job's folder
        parent_job, plain = parent[4:].split(":", 1)
        root = job_dir(Path(data_dir), int(parent_job)) / "agents"
        spec_data = {**spec_data, "agent": plain}
    spec = build_spec(spec_data)
    cancel = CancelToken()
    folder = job_dir(Path(data_dir), job_id)
    last_write = [0.0]
    pending: list[dict[str, Any]] = []
    state = {"stage": "", "progress": 0.0}

    def flush(force: bool = False) -> None:
        if not force and time.monotonic() - last_write[0] < 0.5:
            return
        last_write[0] = time.monotonic()
        with sessions() as session:
            row = session.get(JobRow, job_id)
            row.metrics = [*row.metrics, *pending]
            row.stage, row.progress = state["stage"], state["progress"]
            if row.status == "cancelling":
                cancel.cancel()
            session.commit()
        pending.clear()

    def progress(event: dict[str, Any]) -> None:
        state["stage"] = event.get("stage", state["stage"])
        fraction = _progress_fraction(event, spec)
        if fraction >= 0:
            state["progress"] = fraction
        if event.get("stage") in ("kickstart", "finetune"):
            pending.append({"stage": event["stage"],
                            **{k: event[k] for k in METRIC_KEYS if isinstance(event.get(k), (int, float))}})
        flush(force=event.get("stage") == "done")

    try:
        new_id = run(spec, progress, cancel, job_dir=folder / "work", root=root, out_root=folder / "agents")
    except JobCancelled as stopped:
        flush(force=True)
        _finish(sessions, job_id, "cancelled", log=str(stopped))
    except Exception as error:  # noqa: BLE001 - a failed job records why, whatever it was
        flush(force=True)
        _finish(sessions, job_id, "failed", error=f"{type(error).__name__}: {error}", log=traceback.format_exc())
    else:
        flush(force=True)
        sidecar = json.loads((folder / "agents" / f"{new_id}.json").read_text())
        _finish(sessions, job_id, "done", agent=f"job-{job_id}:{new_id}",
                result={"agent": f"job-{job_id}:{new_id}", "evaluation": sidecar.get("evaluation")})


def _finish(sessions, job_id: int, status: str, *, log: str = "", error: str | None = None,
            agent: str | None = None, result: dict | None = None) -> None:
    with sessions() as session:
        row = session.get(JobRow, job_id)
        row.status, row.finished, row.pid = status, utcnow(), None
        row.log = (row.log + "\n" + log).strip()
        if error is not None:
            row.error = error
        if agent is not None:
            row.result_agent, row.result, row.progress = agent, result, 1.0
        session.commit()


class JobManager:
    """Queue, dispatch, cancel and resume jobs for one service (see the module docstring)."""

    def __init__(self, service, *, start: bool = True):
        self.service = service
        self.settings = service.settings
        self.sessions = service.sessions
        self._processes: dict[int, multiprocessing.process.BaseProcess] = {}
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._lock = threading.Lock()
        self._context = multiprocessing.get_context("spawn")
        self.mark_interrupted()
        service.jobs = self
        self._thread: threading.Thread | None = None
        if start:
            self.start()

    def start(self) -> None:
        """Start the dispatcher thread (once)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._dispatch_loop, name="batlab-jobs", daemon=True)
            self._thread.start()

    def mark_interrupted(self) -> None:
        """Jobs left running by a previous server process cannot still be running: mark them interrupted."""
        with self.sessions() as session:
            for row in session.scalars(select(JobRow).where(JobRow.status.in_(("running", "cancelling")))).all():
                row.status, row.pid = "interrupted", None
                row.log = (row.log + "\ninterrupted: the server stopped while the job ran").strip()
            session.commit()

    # ------------------------------------------------------------------ API

    def create(self, spec: dict[str, Any]) -> dict[str, Any]:
        agent = spec.get("agent")
        if not isinstance(agent, str):
            raise ValueError("the job needs the id of the agent to defend")  # noqa: TRY004 - a 422, not a bug
        self.service.require_network(agent)
        self.service.model(agent)  # NotFound for an unknown agent, before anything is stored
        build_spec(spec)  # every setting checked before the job is stored (the agent was checked above)
        with self.sessions() as session:
            row = JobRow(kind=spec["method"], spec=spec, status="queued", metrics=[])
            session.add(row)
            session.commit()
            job_id = row.id
        self._wake.set()
        return self.get(job_id)

    def get(self, job_id: int) -> dict[str, Any]:
        with self.sessions() as session:
            row = get_row(session, JobRow, job_id, "job")
            return self._public(row)

    def list(self) -> list[dict[str, Any]]:
        with self.sessions() as session:
            return [self._public(r) for r in session.scalars(select(JobRow).order_by(JobRow.id)).all()]

    def cancel(self, job_id: int) -> dict[str, Any]:
        with self.sessions() as session:
            row = get_row(session, JobRow, job_id, "job")
            if row.status == "queued":
                row.status, row.finished = "cancelled", utcnow()
            elif row.status == "running":
                row.status = "cancelling"
            else:
                raise ValueError(f"job {job_id} is {row.status}; only queued or running jobs can be cancelled")
            session.commit()
        return self.get(job_id)

    def resume(self, job_id: int) -> dict[str, Any]:
        with self.sessions() as session:
            row = get_row(session, JobRow, job_id, "job")
            if row.status not in RESUMABLE:
                raise ValueError(f"job {job_id} is {row.status}; only {list(RESUMABLE)} jobs can be resumed")
            row.status, row.error, row.finished = "queued", None, None
            session.commit()
        self._wake.set()
        return self.get(job_id)

    def shutdown(self, *, wait_s: float = 10.0) -> None:
        """Stop dispatching and ask running workers to stop (their jobs stay resumable)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        for process in list(self._processes.values()):
            process.terminate()
            process.join(timeout=wait_s)
        self._processes.clear()

    @staticmethod
    def _public(row: JobRow) -> dict[str, Any]:
        return {"id": row.id, "kind": row.kind, "spec": row.spec, "status": row.status,
                "progress": round(row.progress, 4), "stage": row.stage, "metrics": row.metrics or [],
                "log": row.log, "error": row.error, "result_agent": row.result_agent, "result": row.result,
                "created": row.created.isoformat() + "Z",
                "started": row.started.isoformat() + "Z" if row.started else None,
                "finished": row.finished.isoformat() + "Z" if row.finished else None}

    # ------------------------------------------------------------------ dispatch

    def dispatch_once(self) -> None:
        """Reap finished workers and start queued jobs while slots are free."""
        with self._lock:
            for job_id, process in list(self._processes.items()):
                if not process.is_alive():
                    process.join()
                    del self._processes[job_id]
                    with self.sessions() as session:
                        row = session.get(JobRow, job_id)
                        if row is not None and row.status in ("running", "cancelling"):
                            row.status, row.finished = "failed", utcnow()
                            row.error = f"the worker process exited with code {process.exitcode}"
                            session.commit()
            free = self.settings.max_concurrent_jobs - len(self._processes)
            if free <= 0:
                return
            with self.sessions() as session:
                queued = session.scalars(select(JobRow).where(JobRow.status == "queued").order_by(JobRow.id)
                                         .limit(free)).all()
                for row in queued:
                    process = self._context.Process(
                        target=worker_main, name=f"batlab-job-{row.id}", daemon=True,
                        args=(row.id, self.settings.resolved_database_url, str(self.settings.data_dir.resolve()),
                              str(Path(self.settings.checkpoint_root).resolve())))
                    row.status, row.started = "running", utcnow()
                    session.commit()
                    process.start()
                    row.pid = process.pid
                    session.commit()
                    self._processes[row.id] = process

    def _dispatch_loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.dispatch_once()
            except Exception:  # noqa: BLE001 - keep dispatching; the error is printed for the operator
                traceback.print_exc()
            self._wake.wait(self.settings.job_poll_s)
            self._wake.clear()
