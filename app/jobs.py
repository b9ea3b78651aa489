"""Background jobs in worker processes, never in web threads: defense runs (BAT, Extra, Diversified Start, RADIAL),
self-play training for a kitchen, long evaluations, and experiment grids.

The web process inserts a job row (``queued``); a dispatcher thread starts at most ``max_concurrent_jobs`` worker
processes (``spawn``), each running its job as tasks of the task layer (``core.experiments``: a ``defend`` or ``train`` task in
the job's own folder, an ``evaluate`` task whose states the application service plays and stores, a grid on the
inline backend) and writing its progress, metrics and log into the job row. Cancelling sets ``cancelling``; the
worker polls its row and stops at the next update, leaving a resumable folder (``cancelled``). A service restart marks the jobs that were running as
``interrupted``; ``resume`` queues them again and ``run`` continues from their last checkpoint. A finished job's agent
is ``job-<id>:<layout>/<name>`` everywhere agents are listed.
"""

from __future__ import annotations

import multiprocessing
import threading
import time
import traceback
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from sqlalchemy import select

from app.db import JobRow, make_engine, make_sessionmaker, utcnow
from app.service import AppService, get_row, job_dir
from app.settings import Settings
from core.errors import Refused

RESUMABLE = ("cancelled", "interrupted", "failed")
METRIC_KEYS = ("update", "global_step", "charts/episode_score", "losses/value", "losses/entropy", "epoch",
               "train_loss", "val_loss", "scenario_id", "evaluation_id", "mean", "se", "done", "total", "failed",
               "blocked", "running", "eta_s", "elapsed_s")
EVALUATE = "evaluate"  # the job kind of long evaluations
GRID = "grid"  # an experiment grid (core.experiments); every other kind is a defense method
TRAIN = "train"  # a self-play agent trained for a kitchen with the shipped recipe
RECIPE_SPEC = "queue"  # the spec whose [train] recipe made the shipped agents


def with_recipe(data: dict[str, Any]) -> dict[str, Any]:
    """A defense job's JSON spec with BAT's recipe (``recipe``, default ``DEFAULT_BAT_RECIPE``) filled in where the
    spec leaves a setting out: the fine-tune's steps and the kick-start's stopping rule. Stored so, a job resumes
    with the settings it started with."""
    from core.defense.config import DefenseSpec, bat_recipe

    if data.get("method") == "bat":
        return bat_recipe(data.get("recipe")).filled(data)
    if data.get("recipe") is not None:
        raise Refused(f"recipes are BAT's; a {data.get('method')} job takes its steps as given")
    data = {k: v for k, v in data.items() if k != "recipe"}
    return {**data, "steps": DefenseSpec.steps if data.get("steps") is None else data["steps"]}


def build_spec(data: dict[str, Any]):
    """A ``DefenseSpec`` from a job's JSON spec (``with_recipe`` applied); ``ValueError`` naming an unknown or bad
    field."""
    from core.attack.engine import AttackConfig
    from core.defense.config import DefenseSpec, KickstartConfig

    data = with_recipe(data)
    data.pop("recipe", None)
    nested = {"kickstart": KickstartConfig, "attack": AttackConfig}
    for name, cls in nested.items():
        values = data.get(name) or {}
        unknown = set(values) - {f.name for f in fields(cls)}
        if unknown:
            raise Refused(f"unknown {name} settings {sorted(unknown)}")
        data[name] = cls(**values)
    unknown = set(data) - {f.name for f in fields(DefenseSpec)}
    if unknown:
        raise Refused(f"unknown job settings {sorted(unknown)}")
    spec = DefenseSpec(**data)
    spec.validate()
    return spec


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


def _run_defense(job_id: int, spec_data: dict[str, Any], settings: Settings, progress, cancel) -> dict[str, Any]:
    """The defense as a ``defend`` task of the task layer, run here (this is the job's worker process): the parent
    read from where it lives (a job-made one from its job's folder), the run and the new agent in the job's folder."""
    from core.experiments.execute import execute

    root, plain = AppService(settings).resolve_agent(spec_data["agent"])
    spec = build_spec({**spec_data, "agent": plain})
    progress.fraction = lambda event: _progress_fraction(event, spec)
    folder = job_dir(settings.data_dir, job_id)
    context = {"agents_root": str(folder / "agents"), "parent_root": str(root), "out_root": str(folder / "agents"),
               "job_dir": str(folder / "work"), "work_dir": str(folder), "threads": "1"}
    result = execute("defend", {**asdict(spec), "parent": spec.agent, "agent": None}, context, progress=progress,
                     cancel=cancel)
    return {"agent": f"job-{job_id}:{result['agent']}", "evaluation": result["evaluation"]}


EVALUATION_KEYS = ("id", "scenario_id", "mean", "se", "games", "steps", "trajectory_id")


def _summary(evaluation: dict[str, Any]) -> dict[str, Any]:
    """What a job's result keeps of one stored evaluation."""
    return {k: evaluation[k] for k in EVALUATION_KEYS}


def _run_evaluation(job_id: int, spec: dict[str, Any], settings: Settings, progress, cancel,
                    done: dict[Any, int]) -> dict[str, Any]:
    """A long evaluation as an ``evaluate`` task: the agent on each scenario in turn (the clean start when none),
    each played and stored with its replay by the service; a resumed job skips the scenarios it already evaluated."""
    from core.experiments.execute import execute

    service = AppService(settings)

    def evaluate_state(params: dict[str, Any], entry: dict[str, Any]) -> dict[str, Any]:
        evaluation = service.evaluate(params["agent"], scenario_id=entry["id"], games=params["games"],
                                      steps=params["steps"], seed=params["seed"], max_games=settings.max_job_games,
                                      partner=params.get("partner"))
        return _summary(evaluation)

    params = {"agent": spec["agent"], "partner": spec.get("partner"), "games": spec["games"], "steps": spec["steps"],
              "seed": spec["seed"], "states": [{"id": s} for s in spec["scenario_ids"]],
              "done": {str(s): _summary(service.evaluation(e)) for s, e in done.items()}}
    context = {"agents_root": str(settings.checkpoint_root), "threads": "1"}
    result = execute("evaluate", params, context, progress=progress, cancel=cancel, evaluate_state=evaluate_state)
    return {"evaluations": result["evaluations"]}


def train_params(spec: dict[str, Any], settings: Settings) -> dict[str, Any]:
    """The ``train`` task of a train job: the shipped SP recipe for its layout (``RECIPE_SPEC``'s ``[train]``) with
    the job's steps (default: the recipe's, capped at ``max_train_steps``) and PPO overrides; ``Refused`` naming a
    bad setting."""
    from core.experiments.spec import load_spec
    from core.experiments.tasks import train_task
    from core.training.config import PPOConfig

    params = dict(train_task(load_spec(RECIPE_SPEC), spec["layout"], "sp", spec["seed"]).params)
    steps = spec.get("steps") or min(params["steps"], settings.max_train_steps)
    if steps > settings.max_train_steps:
        raise Refused(f"steps must be at most {settings.max_train_steps} on this server, got {steps}")
    ppo = {**params["ppo"], **spec.get("ppo", {})}
    unknown = sorted((set(ppo) - {f.name for f in fields(PPOConfig)}) | (set(ppo) & {"total_steps", "seed", "device"}))
    if unknown:
        raise Refused(f"unknown or fixed ppo settings {unknown} (steps and seed are the job's own)")
    PPOConfig(**{**ppo, "total_steps": steps, "seed": spec["seed"]}).validate()
    params.pop("reuse", None)
    return {**params, "steps": steps, "ppo": ppo, "eval_games": spec["eval_games"], "eval_steps": spec["eval_steps"]}


def _run_train(job_id: int, spec: dict[str, Any], settings: Settings, progress, cancel) -> dict[str, Any]:
    """A ``train`` task of the task layer in the job's folder: its run in ``work/`` (a resumed job continues from
    its saved state), the new agent in ``agents/``, so it is ``job-<id>:<layout>/sp-s<seed>``."""
    from core.experiments.execute import execute

    folder = job_dir(settings.data_dir, job_id)
    progress.fraction = lambda event: (event["update"] / max(event["total_updates"], 1)
                                       if event.get("stage") == "train" else -1.0)
    context = {"agents_root": str(folder / "agents"), "work_dir": str(folder / "work"), "threads": "1"}
    result = execute("train", train_params(spec, settings), context, progress=progress, cancel=cancel)
    return {"agent": f"job-{job_id}:{result['agent']}", "evaluation": result["evaluation"]}


def grid_spec_path(name: str, settings: Settings) -> Path | None:
    """The operator's spec file ``<spec_dir>/<name>.toml`` when there is one (it wins over a shipped name)."""
    if settings.spec_dir is not None and (settings.spec_dir / f"{name}.toml").is_file():
        return settings.spec_dir / f"{name}.toml"
    return None


def _run_grid(job_id: int, spec_data: dict[str, Any], settings: Settings, progress, cancel) -> dict[str, Any]:
    """An experiment spec run by the grid runner, its tasks one after another in this worker; results are
    content-addressed in one database shared by every grid job, so a resumed or repeated grid skips what is done."""
    from core.defense.jobs import JobCancelled
    from core.experiments.backends import InlineBackend
    from core.experiments.report import write_report
    from core.experiments.runner import run_grid
    from core.experiments.spec import load_spec
    from core.experiments.store import ResultStore

    spec = load_spec(grid_spec_path(spec_data["spec"], settings) or spec_data["spec"])
    folder = job_dir(settings.data_dir, job_id)
    context = {"agents_root": str(settings.checkpoint_root), "work_dir": str(settings.data_dir / "experiments"),
               "out_dir": str(folder / "report"), "documents_dir": str(Path(settings.attack_documents).resolve()),
               "threads": "1"}
    store = ResultStore(f"sqlite:///{(settings.data_dir / 'experiments.db').resolve()}")
    progress.fraction = lambda event: event["done"] / max(event["total"], 1) if event.get("stage") == "grid" else -1
    backend = InlineBackend()  # this job is a worker process already: its tasks run here, one at a time
    started = time.monotonic()
    try:
        results = run_grid(spec, backend, store, context, should_stop=cancel.is_set,
                           progress=lambda event: progress({"stage": "grid", **event}))
    finally:
        backend.close()
    if cancel.is_set():
        raise JobCancelled(f"cancelled with {sum(e['status'] == 'done' for e in results.values())} tasks done")
    paths = write_report(spec, results, folder / "report", command=f"batlab reproduce --spec {spec_data['spec']}",
                         wall_clock_s=time.monotonic() - started, backend="inline (dashboard job)")
    counts = {s: sum(e["status"] == s for e in results.values()) for s in ("done", "failed", "blocked")}
    return {"report": [str(p) for p in paths], "tasks": counts}


class _Progress:
    """The worker's progress callback: buffers metrics and writes them, the stage and the overall fraction into the
    job row at most every half second; reads the row's status to honour a cancel."""

    def __init__(self, sessions, job_id: int, cancel):
        self.sessions, self.job_id, self.cancel = sessions, job_id, cancel
        self.pending: list[dict[str, Any]] = []
        self.stage, self.progress, self.last_write = "", 0.0, 0.0
        self.fraction = lambda event: event["done"] / event["total"] if event.get("stage") == "evaluate" else -1.0

    def flush(self, *, force: bool = False) -> None:
        if not force and time.monotonic() - self.last_write < 0.5:
            return
        self.last_write = time.monotonic()
        with self.sessions() as session:
            row = get_row(session, JobRow, self.job_id, "job")
            row.metrics = [*row.metrics, *self.pending]
            row.stage, row.progress = self.stage, self.progress
            if row.status == "cancelling":
                self.cancel.cancel()
            session.commit()
        self.pending.clear()

    def __call__(self, event: dict[str, Any]) -> None:
        self.stage = event.get("stage", self.stage)
        fraction = self.fraction(event)
        if fraction >= 0:
            self.progress = fraction
        if event.get("stage") in ("kickstart", "finetune", "train", "evaluate", "grid"):
            self.pending.append({"stage": event["stage"], **{k: event[k] for k in METRIC_KEYS
                                                             if isinstance(event.get(k), (int, float))}})
        self.flush(force=event.get("stage") in ("done", "evaluate", "grid"))


def worker_main(job_id: int, settings_json: str) -> None:
    """Entry point of a worker process: run job ``job_id`` to its end, cancellation or failure."""
    import torch

    from core.defense.jobs import CancelToken, JobCancelled

    torch.set_num_threads(1)
    settings = Settings.model_validate_json(settings_json)
    sessions = make_sessionmaker(make_engine(settings.resolved_database_url))
    with sessions() as session:
        row = get_row(session, JobRow, job_id, "job")
        kind, spec_data, metrics = row.kind, row.spec, row.metrics or []
    cancel = CancelToken()
    progress = _Progress(sessions, job_id, cancel)
    try:
        if kind == GRID:
            result = _run_grid(job_id, spec_data, settings, progress, cancel)
        elif kind == TRAIN:
            result = _run_train(job_id, spec_data, settings, progress, cancel)
        elif kind == EVALUATE:
            done = {m.get("scenario_id"): m["evaluation_id"] for m in metrics if m.get("stage") == "evaluate"}
            result = _run_evaluation(job_id, spec_data, settings, progress, cancel, done)
        else:
            result = _run_defense(job_id, spec_data, settings, progress, cancel)
    except JobCancelled as stopped:
        progress.flush(force=True)
        _finish(sessions, job_id, "cancelled", log=str(stopped))
    except Exception as error:  # noqa: BLE001 - a failed job records why, whatever it was
        progress.flush(force=True)
        _finish(sessions, job_id, "failed", error=f"{type(error).__name__}: {error}", log=traceback.format_exc())
    else:
        progress.flush(force=True)
        _finish(sessions, job_id, "done", agent=result.get("agent"), result=result)


def _finish(sessions, job_id: int, status: str, *, log: str = "", error: str | None = None,
            agent: str | None = None, result: dict | None = None) -> None:
    with sessions() as session:
        row = session.get(JobRow, job_id)
        row.status, row.finished, row.pid = status, utcnow(), None
        row.log = (row.log + "\n" + log).strip()
        if error is not None:
            row.error = error
        if result is not None:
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
        # Workers get these settings with absolute paths, whatever their working directory.
        self._worker_settings = self.settings.model_copy(update={
            "data_dir": self.settings.data_dir.resolve(), "checkpoint_root": Path(self.settings.checkpoint_root).resolve(),
            "database_url": self.settings.resolved_database_url,
            "spec_dir": self.settings.spec_dir.resolve() if self.settings.spec_dir else None}).model_dump_json()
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
            raise Refused("the job needs the id of the agent to defend")
        self.service.require_network(agent)
        self.service.model(agent)  # NotFound for an unknown agent, before anything is stored
        spec = with_recipe(spec)
        build_spec(spec)  # every setting checked before the job is stored (the agent was checked above)
        return self._insert(spec["method"], spec)

    def create_evaluation(self, spec: dict[str, Any]) -> dict[str, Any]:
        """Queue a long evaluation: ``agent`` on each of ``scenario_ids`` (the clean start when empty), in
        cross-play with ``partner`` when given."""
        limit = self.settings.max_job_games
        if not 1 <= spec["games"] <= limit:
            raise Refused(f"games must be between 1 and {limit} in an evaluation job, got {spec['games']}")
        if not 1 <= spec["steps"] <= self.settings.max_steps:
            raise Refused(f"steps must be between 1 and {self.settings.max_steps}, got {spec['steps']}")
        _, meta = self.service.model(spec["agent"])
        if spec.get("partner") is not None:
            self.service.partner_model(spec["agent"], spec["partner"])
        for scenario_id in spec["scenario_ids"]:
            scenario = self.service.scenario(scenario_id)
            if scenario["layout"] != meta["layout"]:
                raise Refused(f"scenario {scenario_id} is on {scenario['layout']!r}; agent {spec['agent']} plays "
                                 f"{meta['layout']!r}")
        return self._insert(EVALUATE, spec)

    def create_train(self, spec: dict[str, Any]) -> dict[str, Any]:
        """Queue a self-play agent for ``spec["layout"]`` (a built-in or the user's kitchen) with the shipped
        recipe; every setting is checked before the job is stored."""
        self.service.layout(spec["layout"])  # NotFound for an unknown kitchen
        train_params(spec, self.settings)
        return self._insert(TRAIN, spec)

    def create_grid(self, spec: dict[str, Any]) -> dict[str, Any]:
        """Queue an experiment grid of a shipped spec (by name: requests never name files)."""
        from core.experiments.spec import load_spec, shipped_specs

        extra = sorted(p.stem for p in self.settings.spec_dir.glob("*.toml")) if self.settings.spec_dir else []
        if spec["spec"] not in shipped_specs() + extra:
            raise Refused(f"unknown spec {spec['spec']!r}; this server runs {sorted(shipped_specs() + extra)}")
        load_spec(grid_spec_path(spec["spec"], self.settings) or spec["spec"])
        return self._insert(GRID, spec)

    def _insert(self, kind: str, spec: dict[str, Any]) -> dict[str, Any]:
        with self.sessions() as session:
            row = JobRow(kind=kind, spec=spec, status="queued", metrics=[])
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
                raise Refused(f"job {job_id} is {row.status}; only queued or running jobs can be cancelled")
            session.commit()
        return self.get(job_id)

    def resume(self, job_id: int) -> dict[str, Any]:
        with self.sessions() as session:
            row = get_row(session, JobRow, job_id, "job")
            if row.status not in RESUMABLE:
                raise Refused(f"job {job_id} is {row.status}; only {list(RESUMABLE)} jobs can be resumed")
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
                        args=(row.id, self._worker_settings))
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
