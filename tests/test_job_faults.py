"""Faults of the job system with real processes and a real SQLite file: a server killed with ``kill -9`` mid-job
(its worker stops, the restarted server marks the job interrupted, resume finishes it as if nothing happened), a
worker killed alone (failed, with the signal, and resumable), two workers on one job (the second refuses), and a
restart that finds a live worker still holding a job's lock (ended before the job is marked)."""

from __future__ import annotations

import hashlib
import multiprocessing
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.db import JobRow
from app.jobs import JobManager, job_lock_holder, worker_main
from app.service import AppService, job_dir
from app.settings import Settings
from core.errors import Refused
from tests.test_dashboard_imports import TINY_TRAIN, trained

ROOT = Path(__file__).resolve().parents[1]
UPDATES = 24
JOB = {**TINY_TRAIN, "layout": "cramped_room", "seed": 0, "steps": UPDATES * 2 * 20}
SERVER = """
import sys, time
from pathlib import Path
from app.jobs import JobManager
from app.service import AppService
from app.settings import Settings
if __name__ == "__main__":
    JobManager(AppService(Settings(data_dir=Path(sys.argv[1]), job_poll_s=0.1, start_viser=False)))
    time.sleep(600)
"""


def _settings(data_dir: Path, **extra) -> Settings:
    return Settings(data_dir=data_dir, job_poll_s=0.1, start_viser=False, **extra)


def _wait(manager: JobManager, job_id: int, until, *, timeout_s: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = manager.get(job_id)
        if until(job):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} never reached the awaited state; last seen {job['status']}: {job['log']}")


def _pid(manager: JobManager, job_id: int) -> int | None:
    with manager.sessions() as session:
        return session.get(JobRow, job_id).pid


def _alive(pid: int) -> bool:
    """Running, not a zombie (an orphan's zombie waits for whoever adopted it)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _outcome(settings: Settings, job: dict) -> dict:
    """What an uninterrupted run and a resumed one must share: the result (less the timing) and the agent's files."""
    result = dict(job["result"])
    if "evaluation" in result:
        result["evaluation"] = {k: v for k, v in result["evaluation"].items() if k != "seconds"}
    agents = job_dir(settings.data_dir, job["id"]) / "agents"
    files = {str(p.relative_to(agents)): hashlib.sha256(p.read_bytes()).hexdigest()
             for p in sorted(agents.rglob("*.safetensors"))}
    return {"status": job["status"], "error": job["error"], "result": result, "files": files}


def _reference(settings: Settings, create, updates, total: int, outcome=_outcome) -> dict:
    """A job run once without a fault: what a killed and resumed one must equal."""
    manager = JobManager(AppService(settings))
    try:
        job_id = create(manager)
        done = _wait(manager, job_id, lambda j: j["status"] in ("done", "failed"), timeout_s=180)
        assert done["status"] == "done" and updates(done) == list(range(1, total + 1)), done["log"]
        return outcome(settings, done)
    finally:
        manager.shutdown()


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    """The tiny training job run once without a fault."""
    return _reference(_settings(tmp_path_factory.mktemp("reference")), lambda m: m.create_train(JOB)["id"], trained,
                      UPDATES)


def _finetuned(job: dict) -> list[int]:
    return [m["update"] for m in job["metrics"] if m["stage"] == "finetune"]


def _kill_server_mid_job(tmp_path: Path, create, updates, total: int, reference: dict, *, outcome=_outcome,
                         after: int = 3, **extra) -> None:
    """Start a server process that runs the job ``create`` makes, ``kill -9`` it after ``after`` updates, restart on
    the same database: no writer is left, the job is interrupted, and resume finishes it equal to ``reference``.
    ``extra``: settings of both servers (the subprocess reads them as BATLAB_* variables)."""
    settings = _settings(tmp_path, **extra)
    job_id = create(JobManager(AppService(settings), start=False))
    variables = {f"BATLAB_{k.upper()}": str(v) for k, v in extra.items()}
    server = subprocess.Popen([sys.executable, "-c", SERVER, str(tmp_path)], cwd=ROOT,
                              env={**os.environ, "PYTHONPATH": str(ROOT), **variables})
    try:
        sessions = AppService(settings).sessions

        def row() -> JobRow:
            with sessions() as session:
                return session.get(JobRow, job_id)

        deadline = time.monotonic() + 120
        while not (row().pid and len(updates({"metrics": row().metrics or []})) >= after):
            assert time.monotonic() < deadline and server.poll() is None, row().log
            time.sleep(0.05)
        worker = row().pid
        assert job_lock_holder(job_dir(tmp_path, job_id)) == worker
        os.kill(server.pid, signal.SIGKILL)
        server.wait()
        killed = time.monotonic()
        restarted = JobManager(AppService(settings), start=False)  # the database opens; no writer is left
        waited = time.monotonic() - killed
        assert not _alive(worker) and job_lock_holder(job_dir(tmp_path, job_id)) is None
        assert waited < restarted.orphan_wait_s  # the orphan stopped itself within seconds, it was not ended
        interrupted = restarted.get(job_id)
        assert interrupted["status"] == "interrupted" and "server stopped" in interrupted["log"], interrupted
        assert f"(process {server.pid} died) while the job ran; its worker stopped" in interrupted["log"]
        assert updates(interrupted)[-1] < total
        restarted.resume(job_id)
        restarted.start()
        try:
            done = _wait(restarted, job_id, lambda j: j["status"] in ("done", "failed"), timeout_s=180)
        finally:
            restarted.shutdown()
        assert outcome(settings, done) == reference
        assert updates(done)[-1] == total
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()


@pytest.mark.slow
def test_server_killed_mid_job_leaves_no_writer_and_resume_finishes_it(tmp_path, reference) -> None:
    _kill_server_mid_job(tmp_path, lambda m: m.create_train(JOB)["id"], trained, UPDATES, reference)


@pytest.mark.slow
def test_server_killed_mid_bat_job_leaves_no_writer_and_resume_finishes_it(tmp_path) -> None:
    """The same for a BAT job (kick-start, then the fine-tune killed after 3 updates)."""
    from tests.test_dashboard_jobs import TINY_BAT
    from tests.test_dashboard_jobs import UPDATES as BAT_UPDATES

    create = lambda manager: manager.create(TINY_BAT)["id"]
    reference = _reference(_settings(tmp_path / "reference"), create, _finetuned, BAT_UPDATES)
    _kill_server_mid_job(tmp_path / "killed", create, _finetuned, BAT_UPDATES, reference)


def _evaluated(job: dict) -> list[int]:
    return list(range(1, 1 + sum(1 for m in job["metrics"] if m.get("stage") == "evaluate")))


def _evaluation_job(manager: JobManager) -> int:
    """Ten scenarios (an onion, then a dish, on each reachable counter), each played 48 x 400 by the agent."""
    from core.sim.layouts import load_layout

    counters = load_layout("coordination_ring").reachable_counters
    units = [{"kind": kind, "x": x, "y": y} for kind in ("onion", "dish") for x, y in counters][:10]
    assert len(units) == 10
    ids = [manager.service.create_scenario("coordination_ring", [unit], name=f"{unit}")["id"] for unit in units]
    return manager.create_evaluation({"agent": "coordination_ring/sp-s0", "scenario_ids": ids, "games": 48,
                                      "steps": 400, "seed": 0})["id"]


@pytest.mark.slow
def test_server_killed_mid_evaluation_job_loses_nothing_and_resume_finishes_it(tmp_path) -> None:
    """The same for an evaluation job killed after 3 of its 10 scenarios: the stored evaluations and the result
    (ids included: nothing lost, nothing stored twice) equal an uninterrupted run's."""
    reference = _reference(_settings(tmp_path / "reference"), _evaluation_job, _evaluated, 10)
    _kill_server_mid_job(tmp_path / "killed", _evaluation_job, _evaluated, 10, reference)


GRID_SPEC = """
layouts = ["cramped_room"]
algorithms = ["sp"]
seeds = [0, 1, 2]
eval_games = 2
eval_steps = 20
[train]
sp_steps = 640
ppo = { num_envs = 4, rollout_steps = 20, horizon = 40, checkpoint_every = 1 }
[attack]
methods = []
ground_truth = false
[defense]
methods = []
"""


def _grid_tasks(job: dict) -> list[int]:
    grid = [m for m in job["metrics"] if m.get("stage") == "grid"]
    return list(range(1, 1 + (grid[-1]["done"] if grid else 0)))


def _grid_outcome(settings: Settings, job: dict) -> dict:
    """A grid's tasks and the agents it trained, weight file for weight file (its report's paths differ)."""
    files = {str(p.relative_to(settings.checkpoint_root)): hashlib.sha256(p.read_bytes()).hexdigest()
             for p in sorted(settings.checkpoint_root.rglob("*.safetensors"))}
    return {"status": job["status"], "tasks": job["result"]["tasks"], "files": files}


@pytest.mark.slow
def test_server_killed_mid_grid_job_resumes_to_the_same_agents(tmp_path) -> None:
    """The same for an experiment grid of three training tasks, killed after its first: resume trains the rest (the
    task layer reads the finished one back) and the agents equal an uninterrupted grid's."""
    specs = tmp_path / "specs"
    specs.mkdir()
    (specs / "toy.toml").write_text(GRID_SPEC)

    def settings_of(name: str) -> dict:
        return {"spec_dir": specs, "checkpoint_root": tmp_path / name / "agents"}

    create = lambda manager: manager.create_grid({"spec": "toy"})["id"]
    reference = _reference(_settings(tmp_path / "reference", **settings_of("reference")), create, _grid_tasks, 3,
                           outcome=_grid_outcome)
    assert len(reference["files"]) == 9  # three agents, each with its -init and -mid snapshots
    _kill_server_mid_job(tmp_path / "killed", create, _grid_tasks, 3, reference, outcome=_grid_outcome, after=1,
                         **settings_of("killed"))


@pytest.mark.slow
def test_worker_killed_alone_fails_with_the_signal_and_resumes(tmp_path, reference) -> None:
    settings = _settings(tmp_path)
    manager = JobManager(AppService(settings))
    try:
        job_id = manager.create_train(JOB)["id"]
        _wait(manager, job_id, lambda j: len(trained(j)) >= 3 and _pid(manager, job_id))
        worker = _pid(manager, job_id)
        os.kill(worker, signal.SIGKILL)
        failed = _wait(manager, job_id, lambda j: j["status"] != "running")
        assert failed["status"] == "failed" and failed["error"] == f"worker process {worker} died (signal 9: SIGKILL)"
        assert _pid(manager, job_id) is None and job_lock_holder(job_dir(tmp_path, job_id)) is None
        assert manager.resume(job_id)["status"] == "queued"
        done = _wait(manager, job_id, lambda j: j["status"] in ("done", "failed"))
    finally:
        manager.shutdown()
    assert _outcome(settings, done) == reference


def test_a_second_worker_on_a_job_folder_refuses(tmp_path) -> None:
    """A second worker started on a running job's folder refuses, says so in the log, and leaves the row and the
    folder to the first (a longer job, so that the first still runs; cancelled once the point is made)."""
    settings = _settings(tmp_path)
    manager = JobManager(AppService(settings))
    try:
        job_id = manager.create_train({**JOB, "steps": 10 * UPDATES * 2 * 20})["id"]
        _wait(manager, job_id, lambda j: len(trained(j)) >= 1 and _pid(manager, job_id))
        first = _pid(manager, job_id)
        second = multiprocessing.get_context("spawn").Process(
            target=worker_main, args=(job_id, manager._worker_settings, os.getpid()))
        second.start()
        second.join(timeout=60)
        assert second.exitcode == 0
        refused = manager.get(job_id)
        assert f"refused: the job folder {job_dir(settings.data_dir.resolve(), job_id)} is locked by worker process " \
               f"{first}, which is writing this job; worker process {second.pid} did not run" in refused["log"]
        assert refused["status"] == "running" and refused["error"] is None and _pid(manager, job_id) == first
        assert job_lock_holder(job_dir(tmp_path, job_id)) == first
        _wait(manager, job_id, lambda j: len(trained(j)) > len(trained(refused)))  # the first writes on
        manager.cancel(job_id)
        cancelled = _wait(manager, job_id, lambda j: j["status"] not in ("running", "cancelling"))
    finally:
        manager.shutdown()
    assert cancelled["status"] == "cancelled" and "cancelled during training" in cancelled["log"]
    assert trained(cancelled) == list(range(1, len(trained(cancelled)) + 1))  # one writer's updates, in order


HOLDER = """
import fcntl, os, signal, sys, time
signal.signal(signal.SIGTERM, signal.SIG_IGN)
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX)
os.write(fd, str(os.getpid()).encode())
print("locked", flush=True)
time.sleep(600)
"""


def test_restart_ends_a_live_lock_holder_before_marking_its_job(tmp_path, monkeypatch) -> None:
    """A worker that holds its job's lock and will not stop (one of an older batlab, say): resume refuses while it
    runs, and a restart waits, sends SIGTERM (ignored here), then SIGKILL, and only then marks the job."""
    settings = _settings(tmp_path)
    manager = JobManager(AppService(settings), start=False)
    job_id = manager.create_train(JOB)["id"]
    folder = job_dir(tmp_path, job_id)
    folder.mkdir(parents=True)
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder / ".lock")], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline() == "locked\n"
        with manager.sessions() as session:
            row = session.get(JobRow, job_id)
            row.status, row.pid = "failed", holder.pid
            session.commit()
        with pytest.raises(Refused, match=f"still being written by process {holder.pid}"):
            manager.resume(job_id)
        with manager.sessions() as session:
            session.get(JobRow, job_id).status = "running"
            session.commit()
        monkeypatch.setattr(JobManager, "orphan_wait_s", 0.3)
        monkeypatch.setattr(JobManager, "term_wait_s", 0.5)
        restarted = JobManager(AppService(settings), start=False)
        assert holder.wait(timeout=5) == -signal.SIGKILL
        job = restarted.get(job_id)
        assert job["status"] == "interrupted" and job_lock_holder(folder) is None
        assert f"its worker {holder.pid} still ran and was ended (SIGKILL)" in job["log"]
        assert restarted.resume(job_id)["status"] == "queued"
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()
