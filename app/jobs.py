"""Background jobs in worker processes, never in web threads: defense runs (BAT, Extra, Diversified Start, RADIAL),
self-play training for a kitchen, long evaluations, and experiment grids.

The web process inserts a job row (``queued``); a dispatcher thread starts at most ``max_concurrent_jobs`` worker
processes (``spawn``), each running its job as tasks of the task layer (``core.experiments``: a ``defend`` or ``train`` task in
the job's own folder, an ``evaluate`` task whose states the application service plays and stores, a grid on the
inline backend) and writing its progress, metrics and log into the job row. Cancelling sets ``cancelling``; the
worker polls its row and stops at the next update, leaving a resumable folder (``cancelled``). A service restart marks the jobs that were running as
``interrupted``; ``resume`` queues them again and ``run`` continues from their last checkpoint. A finished job's agent
is ``job-<id>:<layout>/<name>`` everywhere agents are listed.

Faults: a worker never outlives its server (``_watch_parent``), one job has one writer at most (``take_job_lock``:
an exclusive lock on ``<job folder>/.lock`` for the worker's life), a restarted server ends a worker still holding
a lock before it marks the job interrupted (``JobManager.mark_interrupted``), and a worker killed under a live
server leaves its job ``failed`` with the signal named. One database and data folder serve one server at a time.
"""

from __future__ import annotations

import fcntl
import multiprocessing
import os
import signal
import threading
import time
import traceback
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from sqlalchemy import select, update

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
LOCK_FILE = ".lock"  # in the job's folder: its one writer holds an exclusive flock on it
PARENT_POLL_S = 0.5  # how often a worker looks whether its server still lives
ORPHAN_EXIT_S = 5.0  # a worker whose server died stops at its job's next update, or exits after this long
ORPHAN_EXIT_CODE = 75  # the exit status of a worker that left by os._exit once its server was gone


class JobLocked(Exception):
    """Another process holds a job folder's lock: it is writing that job."""

    def __init__(self, folder: Path, holder: int):
        self.folder, self.holder = folder, holder
        who = f"worker process {holder}" if holder else "another process"
        super().__init__(f"the job folder {folder} is locked by {who}, which is writing this job")


def _lock_pid(fd: int) -> int:
    try:
        return int(os.pread(fd, 32, 0).decode().strip() or 0)
    except ValueError:
        return 0


def take_job_lock(folder: Path) -> int:
    """Lock ``<folder>/.lock`` exclusively (``flock``) for this process's life and write its pid there; returns the
    descriptor (keep it open). The OS drops the lock when the process dies, by ``kill -9`` too, so a stale lock
    never blocks a resume. ``JobLocked`` naming the holder when another process has it."""
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _lock_pid(fd)
        os.close(fd)
        raise JobLocked(folder, holder) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def job_lock_holder(folder: Path) -> int | None:
    """The pid holding ``folder``'s job lock (0 when it has not written it yet), None when nobody holds it. Probed
    with a shared lock taken and dropped at once: call it only for jobs this server runs no worker of."""
    try:
        fd = os.open(folder / LOCK_FILE, os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _lock_pid(fd)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def exit_reason(pid: int | None, exitcode: int | None) -> str:
    """Why a worker ended before finishing its job, as the job row states it."""
    if exitcode is not None and exitcode < 0:
        try:
            name = f": {signal.Signals(-exitcode).name}"
        except ValueError:
            name = ""
        return f"worker process {pid} died (signal {-exitcode}{name})"
    return f"worker process {pid} exited with code {exitcode} before finishing the job"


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


def _watch_parent(parent_pid: int, cancel, finished: threading.Event, orphaned: threading.Event, sessions,
                  job_id: int) -> None:
    """A daemon thread of the worker: once its server is gone (``os.getppid()`` no longer ``parent_pid``: an orphan
    is re-parented), cancel the job, which stops at its next update as a cancel does, leaving a resumable folder;
    a job that has not stopped ``ORPHAN_EXIT_S`` later is left by ``os._exit``. Polling the parent pid was chosen
    over ``PR_SET_PDEATHSIG`` (Linux only, and it fires when the spawning *thread*, the dispatcher, ends) and over
    multiprocessing's private parent sentinel."""
    while os.getppid() == parent_pid:
        if finished.wait(PARENT_POLL_S):
            return
    orphaned.set()
    cancel.cancel()
    if finished.wait(ORPHAN_EXIT_S):
        return
    try:
        _finish(sessions, job_id, "interrupted", log=f"interrupted: the server stopped (process {parent_pid} died) "
                f"and the job did not stop within {ORPHAN_EXIT_S:g} s; its worker {os.getpid()} exited")
    finally:
        os._exit(ORPHAN_EXIT_CODE)


def worker_main(job_id: int, settings_json: str, parent_pid: int | None = None) -> None:
    """Entry point of a worker process: run job ``job_id`` to its end, cancellation or failure, holding the job
    folder's lock (a second worker of the job refuses, saying so in the row) and stopping when its server
    ``parent_pid`` dies (the job is then ``interrupted``)."""
    settings = Settings.model_validate_json(settings_json)
    sessions = make_sessionmaker(make_engine(settings.resolved_database_url))
    try:
        # Held until this process ends (never closed: released earlier, a resume could start while this one exits).
        take_job_lock(job_dir(settings.data_dir, job_id))
    except JobLocked as locked:
        with sessions() as session:
            row = get_row(session, JobRow, job_id, "job")
            reason = f"refused: {locked}; worker process {os.getpid()} did not run (one writer per job)"
            row.log = (row.log + "\n" + reason).strip()
            # A row dispatched to this worker fails, saying why; a row that names its writer, or that its writer
            # has finished, keeps its status: it is the writer's.
            if row.status in ("running", "cancelling") and row.pid in (None, os.getpid()):
                row.status, row.finished, row.pid, row.error = "failed", utcnow(), None, reason
            session.commit()
        return
    _run_job(job_id, settings, sessions, parent_pid)


def _run_job(job_id: int, settings: Settings, sessions, parent_pid: int | None) -> None:
    import torch

    from core.defense.jobs import CancelToken, JobCancelled

    torch.set_num_threads(1)
    with sessions() as session:
        row = get_row(session, JobRow, job_id, "job")
        kind, spec_data, metrics = row.kind, row.spec, row.metrics or []
        row.pid = os.getpid()  # also when the server died before it recorded the pid
        session.commit()
    cancel = CancelToken()
    finished, orphaned = threading.Event(), threading.Event()
    if parent_pid is not None:
        threading.Thread(target=_watch_parent, args=(parent_pid, cancel, finished, orphaned, sessions, job_id),
                         name="batlab-parent-watch", daemon=True).start()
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
        if orphaned.is_set():
            _finish(sessions, job_id, "interrupted", log=f"interrupted: the server stopped (process {parent_pid} "
                    f"died) while the job ran; its worker stopped ({stopped})")
        else:
            _finish(sessions, job_id, "cancelled", log=str(stopped))
    except Exception as error:  # noqa: BLE001 - a failed job records why, whatever it was
        progress.flush(force=True)
        _finish(sessions, job_id, "failed", error=f"{type(error).__name__}: {error}", log=traceback.format_exc())
    else:
        progress.flush(force=True)
        _finish(sessions, job_id, "done", agent=result.get("agent"), result=result)
    finally:
        finished.set()


def _finish(sessions, job_id: int, status: str, *, log: str = "", error: str | None = None,
            agent: str | None = None, result: dict | None = None) -> None:
    with sessions() as session:
        row = session.get(JobRow, job_id)
        row.status, row.finished, row.pid = status, utcnow(), None
        row.log = (row.log + "\n" + log).strip()
        if error is not None or status == "done":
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
        """Jobs left running by a previous server process: end the worker that still holds a job's lock, then mark
        the job interrupted (the worker may have recorded its own end meanwhile; that record stands)."""
        with self.sessions() as session:
            running = [(r.id, r.pid) for r in session.scalars(
                select(JobRow).where(JobRow.status.in_(("running", "cancelling")))).all()]
        for job_id, pid in running:
            note = self._end_writer(job_id, pid)
            with self.sessions() as session:
                row = session.get(JobRow, job_id)
                if row.status in ("running", "cancelling"):
                    row.status, row.pid = "interrupted", None
                    row.log = (row.log + "\ninterrupted: the server stopped while the job ran" + note).strip()
                session.commit()

    orphan_wait_s = ORPHAN_EXIT_S + 2 * PARENT_POLL_S + 1.0
    """How long ``mark_interrupted`` waits for a worker whose server died to stop by itself (it does within
    ``ORPHAN_EXIT_S`` and a poll) before it ends it."""
    term_wait_s = 5.0
    """How long it then waits after SIGTERM, and after SIGKILL."""

    def _end_writer(self, job_id: int, recorded_pid: int | None) -> str:
        """Wait for, and failing that end, the process holding job ``job_id``'s lock: waiting first, as an orphaned
        worker stops itself within seconds at a clean point; then SIGTERM, then SIGKILL (a worker of an older
        batlab, or of a second server on this database, would otherwise write the job on). Returns a note for
        the log."""
        folder = job_dir(self.settings.data_dir, job_id)

        def released(wait_s: float) -> bool:
            deadline = time.monotonic() + wait_s
            while job_lock_holder(folder) is not None:
                if time.monotonic() >= deadline:
                    return False
                time.sleep(0.05)
            return True

        holder = job_lock_holder(folder)
        if holder is None:
            return ""
        if released(self.orphan_wait_s):
            return f"; its worker {holder or recorded_pid} stopped"
        pid = job_lock_holder(folder) or recorded_pid
        for sig in (signal.SIGTERM, signal.SIGKILL):
            if pid:
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            if released(self.term_wait_s):
                return f"; its worker {pid} still ran and was ended ({sig.name})"
        return f"; its folder is still locked by process {pid or 'unknown'}, so resume refuses until it is free"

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
        """Queue a cancelled, interrupted or failed job again; refused while a process still holds its folder."""
        with self._lock:  # a worker of ours that recorded its end may still be exiting, its lock held
            own = self._processes.get(job_id)
            if own is not None and self.get(job_id)["status"] in RESUMABLE:
                own.join(timeout=self.term_wait_s)
        with self.sessions() as session:
            row = get_row(session, JobRow, job_id, "job")
            if row.status not in RESUMABLE:
                raise Refused(f"job {job_id} is {row.status}; only {list(RESUMABLE)} jobs can be resumed")
            holder = job_lock_holder(job_dir(self.settings.data_dir, job_id))
            if holder is not None:
                raise Refused(f"job {job_id} is still being written by {f'process {holder}' if holder else 'a process'}"
                              "; resume it once that process has ended")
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
                            reason = exit_reason(process.pid, process.exitcode)
                            row.status, row.finished, row.pid, row.error = "failed", utcnow(), None, reason
                            row.log = (row.log + f"\nfailed: {reason}; resume continues the job").strip()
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
                        args=(row.id, self._worker_settings, os.getpid()))
                    row.status, row.started = "running", utcnow()
                    session.commit()
                    process.start()
                    # Only while it runs: a worker that ended already (a refusal) cleared its pid.
                    session.execute(update(JobRow).where(JobRow.id == row.id, JobRow.status.in_(
                        ("running", "cancelling"))).values(pid=process.pid))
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
