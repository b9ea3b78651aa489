"""Storage faults (issue 27): a full disk while a checkpoint or a file is written leaves the previous files exactly
as they were and says so; a corrupted or truncated checkpoint, or a corrupted database row, is refused with the
reason and never crashes the server."""

from __future__ import annotations

import errno
import io
import sqlite3
from pathlib import Path

import pytest
import torch
from fastapi.testclient import TestClient
from safetensors.torch import save as save_safetensors

from app.main import create_app
from app.settings import Settings
from core.agents import checkpoint
from core.agents.checkpoint import load_checkpoint, save_checkpoint, write_atomic
from core.agents.network import ActorCritic, NetworkConfig
from core.paths import user_root
from core.sim.layouts import load_layout

REAL_SAVE_FILE, REAL_WRITE_BYTES = checkpoint.save_file, Path.write_bytes


def _model(seed: int) -> ActorCritic:
    layout = load_layout("cramped_room")
    torch.manual_seed(seed)
    return ActorCritic(NetworkConfig(layout.height, layout.width))


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _full_disk(*_args, **_kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


@pytest.mark.parametrize("stage", ["weights", "sidecar"])
def test_a_full_disk_during_a_checkpoint_leaves_the_previous_one_intact(tmp_path, monkeypatch, stage: str) -> None:
    weights = tmp_path / "agent.safetensors"
    save_checkpoint(weights, _model(0), {"layout": "cramped_room", "seed": 0})
    before = _files(tmp_path)
    if stage == "weights":
        def half_then_full(tensors, path, metadata=None):
            Path(path).write_bytes(b"\0" * 100)  # part of the file made it to disk
            _full_disk()
        monkeypatch.setattr(checkpoint, "save_file", half_then_full)
    else:  # the weights were written whole; the sidecar's write fails
        monkeypatch.setattr(Path, "write_bytes", lambda self, data: _full_disk() if self.name.endswith(".json.tmp")
                            else REAL_WRITE_BYTES(self, data))
    with pytest.raises(OSError, match="No space left on device") as failed:
        save_checkpoint(weights, _model(1), {"layout": "cramped_room", "seed": 1})
    assert failed.value.errno == errno.ENOSPC and "agent.safetensors" in str(failed.value)
    assert _files(tmp_path) == before  # the same files, byte for byte, and no temporary left
    monkeypatch.setattr(checkpoint, "save_file", REAL_SAVE_FILE)
    monkeypatch.setattr(Path, "write_bytes", REAL_WRITE_BYTES)
    model, _ = load_checkpoint(weights)
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), _model(0).state_dict().values(),
                                                 strict=True))


def test_a_full_disk_during_an_atomic_write_keeps_the_previous_file(tmp_path, monkeypatch) -> None:
    target = tmp_path / "result.json"
    write_atomic(target, b'{"old": true}')
    monkeypatch.setattr(Path, "write_bytes", lambda self, data: _full_disk())
    with pytest.raises(OSError, match="the previous file is kept"):
        write_atomic(target, b'{"new": true}')
    monkeypatch.setattr(Path, "write_bytes", REAL_WRITE_BYTES)
    assert target.read_bytes() == b'{"old": true}' and sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]


@pytest.fixture
def client(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, start_viser=False), jobs=False)
    with TestClient(app, raise_server_exceptions=False) as test_client:
        yield test_client


def _import(client, data: bytes, name: str):
    return client.post("/api/agents/import", data={"layout": "cramped_room", "name": name},
                       files={"file": ("agent.safetensors", io.BytesIO(data), "application/octet-stream")})


def test_a_full_disk_during_an_upload_is_said_and_stores_nothing(client, monkeypatch, tmp_path) -> None:
    assert user_root() == tmp_path.resolve()  # the server's data folder: nothing of this lands in the repository
    data = save_safetensors({k: v.contiguous() for k, v in _model(0).state_dict().items()})
    monkeypatch.setattr(checkpoint, "save_file", _full_disk)
    response = _import(client, data, "full")
    assert response.status_code == 507 and "disk is full" in response.json()["detail"]
    monkeypatch.setattr(checkpoint, "save_file", REAL_SAVE_FILE)  # (not undo(): that would drop the conftest's home)
    assert not list(user_root().rglob("full.*"))
    assert _import(client, data, "full").status_code == 201  # once there is room, the same upload works


def test_a_truncated_or_corrupted_checkpoint_is_refused_with_the_reason(client) -> None:
    data = save_safetensors({k: v.contiguous() for k, v in _model(0).state_dict().items()})
    assert _import(client, data, "victim").status_code == 201
    weights = next(user_root().rglob("victim.safetensors"))
    body = {"agent": "cramped_room/victim", "games": 2, "steps": 10}
    weights.write_bytes(weights.read_bytes()[: len(data) // 2])  # truncated on disk after it was stored
    response = client.post("/api/evaluations", json=body)
    assert response.status_code == 400 and "victim" in response.json()["detail"]
    sidecar = weights.with_suffix(".json")
    sidecar.write_text("{ not json")
    response = client.post("/api/evaluations", json=body)
    assert response.status_code == 400 and response.json()["detail"]
    assert client.get("/api/agents").status_code == 200  # the rest of the catalogue is still served


def test_a_corrupted_database_row_is_refused_with_the_reason(client, tmp_path) -> None:
    created = client.post("/api/scenarios", json={"layout": "coordination_ring", "name": "ok", "units": []})
    assert created.status_code == 201
    scenario = created.json()["id"]
    with sqlite3.connect(tmp_path / "batlab.db") as connection:
        connection.execute("UPDATE scenarios SET units = ? WHERE id = ?", ("{ not json", scenario))
    response = client.get(f"/api/scenarios/{scenario}")
    assert response.status_code == 409 and "corrupted" in response.json()["detail"], response.text
    assert client.get("/api/agents").status_code == 200  # the server goes on


def test_a_full_database_refuses_a_game_with_the_reason_and_stores_none_of_it(client) -> None:
    """SQLite's own "database or disk is full" (its page limit set to the pages it has): storing an evaluation and
    its trajectory is answered 507 and leaves neither behind; with room again the same request is stored."""
    from sqlalchemy import event

    engine = client.app.state.service.engine

    def no_room(connection, _record) -> None:
        pages = connection.execute("PRAGMA page_count").fetchone()[0]
        connection.execute(f"PRAGMA max_page_count = {pages}")

    body = {"agent": "coordination_ring/sp-s0", "games": 2, "steps": 400}
    engine.dispose()
    event.listen(engine, "connect", no_room)
    try:
        response = client.post("/api/evaluations", json=body)
    finally:
        event.remove(engine, "connect", no_room)
        engine.dispose()
    assert response.status_code == 507 and "disk is full" in response.json()["detail"], response.text
    assert client.get("/api/evaluations").json() == []
    assert client.get("/api/trajectories/1").status_code == 404
    assert client.post("/api/evaluations", json=body).status_code == 201
