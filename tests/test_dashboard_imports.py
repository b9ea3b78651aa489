"""Your agent, your kitchen, through the REST API: uploaded agents (ONNX, safetensors) checked and listed at once or
refused with nothing stored, .layout uploads, a kitchen drawn and validated, then played, attacked and trained on."""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import pytest
import torch
from fastapi.testclient import TestClient
from safetensors.torch import save

from app.jobs import JobManager
from app.main import create_app
from app.service import AppService
from app.settings import Settings
from core.agents.imports.onnx_export import export_actor_critic
from core.agents.network import ActorCritic, NetworkConfig
from core.paths import user_agents_root, user_layouts_root
from core.sim.layouts import load_layout
from tests.test_dashboard_jobs import _wait

UPLOAD_LIMIT = 512 * 1024
DRAWN = ["XXXPXXX",
         "O 1   D",
         "X  X  X",
         "S   2 X",
         "XXXXXXX"]
LAYOUT_FILE = '''{
    "grid":  """XXPXXX
                O  2 O
                X1   X
                XDXSXX""",
    "start_bonus_orders": [],
    "start_all_orders" : [{ "ingredients" : ["onion", "onion", "onion"]}],
    "rew_shaping_params": None
}
'''


@pytest.fixture
def client(user_home):
    """A dashboard per test whose folder is the test's own BATLAB_HOME: what one test imports is never listed in
    another (a module-wide dashboard kept listing an earlier test's agents from its cache)."""
    settings = Settings(data_dir=user_home, max_games=8, max_steps=60, start_viser=False,
                        max_upload_bytes=UPLOAD_LIMIT)
    service = AppService(settings)
    JobManager(service, start=False)
    with TestClient(create_app(settings, service=service)) as test_client:
        yield test_client


def small_network(layout: str, *, seed: int = 0) -> ActorCritic:
    kitchen = load_layout(layout)
    torch.manual_seed(seed)
    return ActorCritic(NetworkConfig(height=kitchen.height, width=kitchen.width, conv_filters=4, hidden_size=16))


def safetensors_bytes(model: ActorCritic) -> bytes:
    return save({k: v.contiguous() for k, v in model.state_dict().items()})


def onnx_bytes(model: ActorCritic, tmp_path: Path) -> bytes:
    export_actor_critic(model, tmp_path / "agent.onnx")
    return (tmp_path / "agent.onnx").read_bytes()


def upload(client, data: bytes, filename: str, *, layout: str, name: str, **form):
    return client.post("/api/agents/import", data={"layout": layout, "name": name, **form},
                       files={"file": (filename, data, "application/octet-stream")})


def stored_files() -> list[Path]:
    return sorted(p for root in (user_agents_root(), user_layouts_root()) if root.is_dir()
                  for p in root.rglob("*") if p.is_file())


def test_uploaded_agents_are_listed_at_once_and_play_alike(client, tmp_path) -> None:
    """The same network uploaded as safetensors and as ONNX: both listed at once, same evaluation with one seed."""
    model = small_network("cramped_room")
    for data, filename, name in ((safetensors_bytes(model), "weights.safetensors", "mine-st"),
                                 (onnx_bytes(model, tmp_path), "policy.onnx", "mine-onnx")):
        response = upload(client, data, filename, layout="cramped_room", name=name)
        assert response.status_code == 201, response.json()
        assert response.json()["id"] == f"cramped_room/{name}" and response.json()["source"] == "imported"
    listed = {a["id"]: a for a in client.get("/api/agents", params={"layout": "cramped_room"}).json()}
    assert listed["cramped_room/mine-onnx"]["format"] == "onnx" and listed["cramped_room/mine-st"]["format"] == "batlab"
    sidecar = client.get("/api/agents/cramped_room/mine-onnx").json()
    assert sidecar["made_by"] == "dashboard" and sidecar["source"]["filename"] == "policy.onnx"
    scores = [client.post("/api/evaluations", json={"agent": f"cramped_room/{name}", "games": 4, "steps": 30,
                                                    "seed": 3}).json() for name in ("mine-st", "mine-onnx")]
    assert scores[0]["mean"] == scores[1]["mean"]
    again = upload(client, safetensors_bytes(model), "weights.safetensors", layout="cramped_room", name="mine-st")
    assert again.status_code == 400 and "exists already" in again.json()["detail"]


def _nan_weights() -> bytes:
    model = small_network("cramped_room")
    with torch.no_grad():
        model.logits_head.bias[0] = float("nan")
    return safetensors_bytes(model)


def _torch_save() -> bytes:
    buffer = io.BytesIO()
    torch.save(small_network("cramped_room").state_dict(), buffer)
    return buffer.getvalue()


@pytest.mark.parametrize("make, filename, form, message", [
    (lambda: safetensors_bytes(small_network("coordination_ring")), "ring.safetensors", {},
     "trained on another grid size"),
    (_nan_weights, "nan.safetensors", {}, "not finite"),
    (lambda: b"\0" * (UPLOAD_LIMIT + 1), "huge.onnx", {}, "over the upload limit of 0.5 mib"),
    (lambda: pickle.dumps({"conv1.weight": [1.0]}), "sneaky.safetensors", {}, "is a python pickle"),
    (_torch_save, "model.safetensors", {}, "zip archive"),
    (lambda: b"def policy(obs): return 0\n", "policy.py", {}, "never runs uploaded code"),
    (lambda: b"policy:act", "entry.txt", {"format": "python"}, "never runs uploaded code"),
    (lambda: b"\x08\x07\x12\x04junk", "truncated.onnx", {}, "onnx"),
    (lambda: safetensors_bytes(small_network("cramped_room")), "w.safetensors", {"layout": "atlantis"},
     "unknown layout"),
])
def test_refused_uploads_store_nothing(client, make, filename, form, message) -> None:
    before = client.get("/api/agents").json()
    response = upload(client, make(), filename, **{"layout": "cramped_room", "name": "refused", **form})
    assert response.status_code == 400 and message in response.json()["detail"].lower(), response.json()
    assert stored_files() == [] and client.get("/api/agents").json() == before


def test_layout_file_upload_is_a_kitchen_everywhere(client) -> None:
    response = client.post("/api/layouts/import", json={"text": LAYOUT_FILE, "filename": "wide_room.layout"})
    assert response.status_code == 201, response.json()
    kitchen = response.json()
    assert kitchen["name"] == "wide_room" and not kitchen["builtin"] and kitchen["rows"][1] == "O  2 O"
    assert "wide_room" in [layout["name"] for layout in client.get("/api/layouts").json()]
    assert "wide_room/scripted-s0" in [a["id"] for a in client.get("/api/agents", params={"layout": "wide_room"}).json()]
    for body, message in (({"text": LAYOUT_FILE, "name": "wide_room"}, "exists already"),
                          ({"text": "{'grid': __import__('os').system('true')}", "name": "evil"}, "line 1"),
                          ({"text": LAYOUT_FILE.replace("O  2 O", "O X2 O"), "name": "walled"}, "no chef can reach a pot"),
                          ({"text": LAYOUT_FILE}, "give the kitchen a name")):
        refused = client.post("/api/layouts/import", json=body)
        assert refused.status_code == 400 and message in refused.json()["detail"], (body, refused.json())
    assert [p.name for p in stored_files()] == ["wide_room.json", "wide_room.layout"]


def test_drawn_kitchen_is_validated_saved_played_and_attacked(client) -> None:
    broken = [DRAWN[0].replace("P", "X"), DRAWN[1].replace("D", " "), *DRAWN[2:]]
    checked = client.post("/api/layouts/validate", json={"rows": broken}).json()
    assert not checked["ok"] and [p.split(" (")[0] for p in checked["problems"]] == [
        "no pot", "no dish dispenser", "floor on the border at row 1, column 6: the kitchen must be walled in"]
    assert client.post("/api/layouts", json={"name": "my_kitchen", "rows": broken}).status_code == 400
    assert stored_files() == []
    assert client.post("/api/layouts/validate", json={"rows": DRAWN}).json() == {"ok": True, "problems": []}
    saved = client.post("/api/layouts", json={"name": "my_kitchen", "rows": DRAWN})
    assert saved.status_code == 201 and saved.json()["provenance"] == "drawn in the dashboard"
    assert client.post("/api/layouts", json={"name": "my_kitchen", "rows": DRAWN}).status_code == 400
    scripted = client.post("/api/evaluations", json={"agent": "my_kitchen/scripted-s0", "games": 2, "steps": 60})
    assert scripted.status_code == 201 and scripted.json()["mean"] > 0  # the scripted pair delivers in it
    assert upload(client, safetensors_bytes(small_network("my_kitchen")), "w.safetensors", layout="my_kitchen",
                  name="drawn-agent").status_code == 201
    attack = client.post("/api/attacks", json={"agent": "my_kitchen/drawn-agent", "k": 2, "trajectories": 2,
                                               "trajectory_steps": 20})
    assert attack.status_code == 200, attack.json()
    counters = {tuple(c) for c in saved.json()["reachable_counters"]}
    assert attack.json()["layout"] == "my_kitchen" and len(attack.json()["top_states"]) == 2
    assert all((u["x"], u["y"]) in counters for u in attack.json()["units"] if u["kind"] != "pot_onions")


def test_new_agents_and_kitchens_reach_the_viser_pickers_at_once(tmp_path) -> None:
    from app.scene import start_scene
    from tests.test_dashboard_scene import free_port

    service = AppService(Settings(data_dir=tmp_path, start_viser=False))
    server, scene = start_scene(service, host="127.0.0.1", port=free_port())
    try:
        view = scene.view(server)
        scene.views[0] = view  # as a connection registers its view
        assert "my_kitchen" not in view.gui.kitchen.layout.options
        service.save_kitchen("my_kitchen", DRAWN)
        assert view.gui.kitchen.layout.options[-1] == "my_kitchen"
        service.import_agent(safetensors_bytes(small_network("coordination_ring")), filename="w.safetensors",
                             layout="coordination_ring", name="uploaded", options={})
        assert "coordination_ring/uploaded" in view.gui.kitchen.agent.options
    finally:
        scene.close()
        server.stop()


TINY_TRAIN = {"layout": "my_kitchen", "steps": 2 * 2 * 20, "eval_games": 2, "eval_steps": 20,
              "ppo": {"num_envs": 2, "rollout_steps": 20, "horizon": 40, "minibatches": 2, "bf16": False}}


def test_train_job_on_a_drawn_kitchen(tmp_path) -> None:
    """Drawn, then trained on (2 PPO updates of 2 games) in a worker process; its agent is listed and plays."""
    settings = Settings(data_dir=tmp_path, job_poll_s=0.1, start_viser=False, max_train_steps=1000)
    with TestClient(create_app(settings)) as client:
        assert client.post("/api/layouts", json={"name": "my_kitchen", "rows": DRAWN}).status_code == 201
        for bad, status, message in (({"steps": 1001}, 400, "at most 1000"), ({"layout": "atlantis"}, 404, "unknown"),
                                     ({"ppo": {"seed": 3}}, 400, "fixed ppo settings ['seed']"),
                                     ({"ppo": {"rollout_steps": 7}}, 400, "must divide the horizon")):
            response = client.post("/api/jobs/train", json={**TINY_TRAIN, **bad})
            assert response.status_code == status and message in response.json()["detail"], response.json()
        job = client.post("/api/jobs/train", json=TINY_TRAIN).json()
        assert job["kind"] == "train" and job["status"] == "queued"
        done = _wait(client, job["id"], lambda j: j["status"] in ("done", "failed"))
        assert done["status"] == "done", (done["error"], done["log"])
        assert trained(done) == [1, 2]
        assert done["result_agent"] == f"job-{job['id']}:my_kitchen/sp-s0" and done["progress"] == 1.0
        agents = {a["id"]: a for a in client.get("/api/agents", params={"layout": "my_kitchen"}).json()}
        assert agents[done["result_agent"]]["steps"] == 80
        evaluation = client.post("/api/evaluations", json={"agent": done["result_agent"], "games": 2, "steps": 20})
        assert evaluation.status_code == 201


def trained(job: dict) -> list[int]:
    return [m["update"] for m in job["metrics"] if m["stage"] == "train"]


@pytest.mark.slow
def test_train_job_cancels_and_resumes_where_it_stopped(tmp_path) -> None:
    settings = Settings(data_dir=tmp_path, job_poll_s=0.1, start_viser=False)
    updates = 30
    spec = {**TINY_TRAIN, "layout": "cramped_room", "steps": updates * 2 * 20}
    with TestClient(create_app(settings)) as client:
        job_id = client.post("/api/jobs/train", json=spec).json()["id"]
        running = _wait(client, job_id, lambda j: len(trained(j)) >= 3)
        assert running["status"] == "running" and 0 < running["progress"] < 1
        client.post(f"/api/jobs/{job_id}/cancel")
        cancelled = _wait(client, job_id, lambda j: j["status"] == "cancelled")
        stopped_at = trained(cancelled)[-1]
        assert stopped_at < updates and "cancelled during training" in cancelled["log"]
        assert client.post(f"/api/jobs/{job_id}/resume").json()["status"] == "queued"
        done = _wait(client, job_id, lambda j: j["status"] in ("done", "failed"))
        assert done["status"] == "done", done["error"]
        assert trained(done) == list(range(1, updates + 1))  # continued from the saved update, never restarted
