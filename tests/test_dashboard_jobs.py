"""The job lifecycle with a tiny BAT job in real worker processes: create, progress, cancel, resume, a service
restart in the middle of the job, and the finished job's agent appearing as a new agent."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

from app.jobs import JobManager
from app.main import create_app
from app.service import AppService
from app.settings import Settings

UPDATES = 40
TINY_BAT = {
    "method": "bat", "agent": "coordination_ring/sp-s0", "steps": 4 * 20 * UPDATES, "attack_states": 2,
    "random_states": 1, "kickstart": {"trajectories": 4, "trajectory_steps": 60, "epochs": 3, "batch_size": 256},
    "attack": {"trajectories": 2, "trajectory_steps": 40},
    "ppo": {"num_envs": 4, "rollout_steps": 20, "horizon": 40, "checkpoint_every": 1}, "eval_games": 2,
    "eval_steps": 20,
}


def _wait(client: TestClient, job_id: int, until, *, timeout_s: float = 180.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = client.get(f"/api/jobs/{job_id}").json()
        if until(job):
            return job
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} never reached the awaited state; last seen {job['status']} {job['stage']}")


def _finetune_updates(job: dict) -> list[int]:
    return [m["update"] for m in job["metrics"] if m["stage"] == "finetune"]


@pytest.mark.slow
def test_bat_job_lifecycle_with_cancel_resume_and_restart(tmp_path) -> None:
    settings = Settings(data_dir=tmp_path, job_poll_s=0.1, start_viser=False)
    with TestClient(create_app(settings)) as client:
        job = client.post("/api/jobs", json=TINY_BAT).json()
        job_id = job["id"]
        running = _wait(client, job_id, lambda j: len(_finetune_updates(j)) >= 3)
        assert running["status"] == "running" and 0.3 < running["progress"] < 1.0
        kickstart = [m for m in running["metrics"] if m["stage"] == "kickstart"]
        assert [m["epoch"] for m in kickstart] == [1, 2, 3] and all("val_loss" in m for m in kickstart)
        assert client.post(f"/api/jobs/{job_id}/cancel").json()["status"] == "cancelling"
        cancelled = _wait(client, job_id, lambda j: j["status"] == "cancelled")
        stopped_at = _finetune_updates(cancelled)[-1]
        assert stopped_at < UPDATES and "cancelled during fine-tuning" in cancelled["log"]
        assert client.post(f"/api/jobs/{job_id}/resume").json()["status"] == "queued"
        _wait(client, job_id, lambda j: j["status"] == "running" and _finetune_updates(j)[-1] > stopped_at + 1)
    # The TestClient's shutdown stopped the manager and its worker mid-job, as a server restart would.
    service = AppService(settings)
    restarted = JobManager(service, start=False)
    interrupted = restarted.get(job_id)
    assert interrupted["status"] == "interrupted" and "server stopped" in interrupted["log"]
    with TestClient(create_app(settings, service=service)) as client:
        restarted.start()
        assert client.post(f"/api/jobs/{job_id}/resume").json()["status"] == "queued"
        done = _wait(client, job_id, lambda j: j["status"] in ("done", "failed"))
        assert done["status"] == "done", done["error"]
        updates = _finetune_updates(done)
        assert updates[-1] == UPDATES and updates.count(1) == 1  # resumed from checkpoints, never restarted
        assert done["result_agent"] == f"job-{job_id}:coordination_ring/bat_sp-s0" and done["progress"] == 1.0
        agents = {a["id"]: a for a in client.get("/api/agents", params={"layout": "coordination_ring"}).json()}
        new = agents[done["result_agent"]]
        assert new["source"] == f"job {job_id}" and new["parent"] == "coordination_ring/sp-s0"
        evaluation = client.post("/api/evaluations", json={"agent": done["result_agent"], "games": 2,
                                                           "steps": 20}).json()
        assert evaluation["agent"] == done["result_agent"]


@pytest.mark.slow
def test_evaluation_job_runs_in_a_worker_and_stores_each_scenario(tmp_path) -> None:
    from core.sim.layouts import load_layout

    counter = load_layout("coordination_ring").reachable_counters[0]
    settings = Settings(data_dir=tmp_path, job_poll_s=0.1, start_viser=False, max_games=4, max_job_games=12,
                        max_steps=40)
    with TestClient(create_app(settings)) as client:
        scenario = client.post("/api/scenarios", json={
            "layout": "coordination_ring", "units": [{"kind": "onion", "x": counter[0], "y": counter[1]}]}).json()
        body = {"agent": "coordination_ring/sp-s0", "scenario_ids": [scenario["id"]], "games": 12, "steps": 40}
        for bad, status, message in (({"games": 13}, 400, "between 1 and 12"), ({"steps": 41}, 400, "between 1 and 40"),
                                     ({"scenario_ids": [999]}, 404, "unknown scenario"),
                                     ({"agent": "cross/sp-s0"}, 400, "is on 'coordination_ring'")):
            response = client.post("/api/jobs/evaluations", json={**body, **bad})
            assert response.status_code == status and message in response.json()["detail"], bad
        assert client.get("/api/jobs").json() == []
        job = client.post("/api/jobs/evaluations", json=body).json()
        assert job["kind"] == "evaluate" and job["status"] == "queued"
        done = _wait(client, job["id"], lambda j: j["status"] in ("done", "failed"))
        assert done["status"] == "done", done["error"]
        (result,) = done["result"]["evaluations"]
        assert result["games"] == 12 and result["scenario_id"] == scenario["id"]  # above the web route's limit of 4
        stored = client.get("/api/evaluations", params={"scenario_id": scenario["id"]}).json()
        assert [e["id"] for e in stored] == [result["id"]] and stored[0]["mean"] == result["mean"]
        assert client.get(f"/api/trajectories/{result['trajectory_id']}").json()["steps"] == 40


@pytest.mark.slow
def test_grid_job_reports_progress_and_its_report(tmp_path) -> None:
    """An experiment grid as a dashboard job: progress is tasks done / total, the report lands in the job folder."""
    specs = tmp_path / "specs"
    specs.mkdir()
    (specs / "toy.toml").write_text("""
layouts = ["cramped_room"]
algorithms = ["sp"]
seeds = [0]
eval_games = 2
eval_steps = 20
[train]
sp_steps = 160
ppo = { num_envs = 4, rollout_steps = 20, horizon = 40, checkpoint_every = 1 }
[attack]
methods = ["first-order", "random"]
ground_truth = false
config = { trajectories = 2, trajectory_steps = 20, eval_games = 2, eval_steps = 20, k = 2, k_random = 2 }
[defense]
methods = []
""")
    settings = Settings(data_dir=tmp_path / "data", checkpoint_root=tmp_path / "agents", spec_dir=specs,
                        job_poll_s=0.1, start_viser=False)
    with TestClient(create_app(settings)) as client:
        response = client.post("/api/jobs/grids", json={"spec": "nowhere"})
        assert response.status_code == 400 and "unknown spec 'nowhere'" in response.json()["detail"]
        assert client.post("/api/jobs/grids", json={"spec": "../etc/passwd"}).status_code == 400
        job = client.post("/api/jobs/grids", json={"spec": "toy"}).json()
        assert job["kind"] == "grid"
        done = _wait(client, job["id"], lambda j: j["status"] in ("done", "failed"))
        assert done["status"] == "done", done["error"]
        assert done["result"]["tasks"] == {"done": 2, "failed": 0, "blocked": 0}
        grid = [m for m in done["metrics"] if m["stage"] == "grid"]
        assert grid[-1]["done"] == grid[-1]["total"] == 2 and done["progress"] == 1.0
        assert any(path.endswith("attack.md") for path in done["result"]["report"])
        assert (tmp_path / "agents" / "cramped_room" / "sp-s0.json").exists()


@pytest.mark.slow
def test_grid_job_of_the_defense_spec_rebuilds_table_one_from_committed_files(tmp_path) -> None:
    """The dashboard's grid job and the command line share one task layer: Table I from the committed measurements,
    nothing measured."""
    from pathlib import Path

    settings = Settings(data_dir=tmp_path / "data", job_poll_s=0.1, start_viser=False)
    with TestClient(create_app(settings)) as client:
        job = client.post("/api/jobs/grids", json={"spec": "defense"}).json()
        done = _wait(client, job["id"], lambda j: j["status"] in ("done", "failed"), timeout_s=120)
        assert done["status"] == "done", done["error"]
        assert done["result"]["tasks"] == {"done": 42, "failed": 0, "blocked": 0}
        (table,) = [Path(p) for p in done["result"]["report"] if p.endswith("defense.md")]
        assert table.read_text() == (Path(__file__).resolve().parents[1] / "docs/results/defense.md").read_text()
