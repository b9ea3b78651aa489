"""The workspaces over REST: what the landing page does (create, follow, change with the key, undo, save, open a
saved comparison), each change redrawn in the scenes showing the workspace, refusals changing nothing."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.scene import start_scene
from app.service import AppService
from app.settings import Settings
from core.sim.layouts import load_layout
from tests.test_dashboard_scene import free_port

RING = load_layout("coordination_ring")


@pytest.fixture
def setup(tmp_path):
    service = AppService(Settings(data_dir=tmp_path, max_games=4, max_steps=40, start_viser=False))
    server, scene = start_scene(service, host="127.0.0.1", port=free_port())
    with TestClient(create_app(service.settings, service=service, jobs=False)) as client:
        yield client, scene
    scene.close()
    server.stop()


def _onion(cell) -> dict:
    return {"kind": "onion", "x": cell[0], "y": cell[1], "count": 1}


def test_a_put_through_the_api_is_redrawn_in_the_scene(setup) -> None:
    client, scene = setup
    created = client.post("/api/workspaces", json={}).json()
    view = scene.view(scene.server, scene.workspaces.get(created["id"]))
    key = {"X-Workspace-Key": created["key"]}
    counter = RING.reachable_counters[0]
    answer = client.put(f"/api/workspaces/{created['id']}", json={"units": [_onion(counter)]}, headers=key)
    assert answer.status_code == 200 and answer.json()["units"] == [_onion(counter)]
    assert [k for k, h in view.kitchen.counters[counter].kinds.items() if h.visible] == ["onion"]
    assert "1 / 3" in view.gui.status.content
    answer = client.put(f"/api/workspaces/{created['id']}", json={"layout": "cross", "agent": "cross/extra_sp-s0"},
                        headers=key)
    assert answer.json()["layout"] == "cross" and answer.json()["agent"] == "cross/extra_sp-s0"
    assert view.kitchen.layout.name == "cross" and view.gui.kitchen.agent.value == "cross/extra_sp-s0"


def test_a_long_poll_answers_at_a_change_not_at_a_frame(setup) -> None:
    """What the page waits on: GET .../changes?after=V answers the moment the workspace changes after version V
    (here from another thread, as the scene changes it), and at its timeout when only replay frames moved."""
    import threading
    import time

    client, scene = setup
    created = client.post("/api/workspaces", json={}).json()
    workspace = scene.workspaces.get(created["id"])
    url = f"/api/workspaces/{created['id']}/changes"
    assert client.get(url, params={"after": -1}).json()["version"] == created["version"]  # already newer: at once
    started = time.monotonic()
    threading.Timer(0.3, lambda: workspace.click_cell(*RING.reachable_counters[0])).start()
    answer = client.get(url, params={"after": created["version"], "timeout_s": 10}).json()
    assert answer["units"] == [_onion(RING.reachable_counters[0])] and time.monotonic() - started < 5
    workspace.show_games({"one": workspace.service.evaluate(workspace.agent(), games=1, steps=10)["trajectory_id"]})
    version = client.get(f"/api/workspaces/{created['id']}").json()["version"]
    threading.Timer(0.2, lambda: workspace.show_frame(5)).start()
    started = time.monotonic()
    answer = client.get(url, params={"after": version, "timeout_s": 1.5}).json()
    assert time.monotonic() - started >= 1.4 and answer["replay"]["t"] == 5  # the frame did not wake it
    assert workspace.viewers == 0  # a waiting page is no scene on a screen


def test_changes_need_the_key_and_refusals_change_nothing(setup) -> None:
    client, _ = setup
    created = client.post("/api/workspaces", json={}).json()
    url, key = f"/api/workspaces/{created['id']}", {"X-Workspace-Key": created["key"]}
    before = client.get(url).json()
    assert "key" not in before  # following needs only the id; the key is given once, to the creator
    assert client.put(url, json={"layout": "cross"}).status_code == 422  # no key at all
    wrong = client.put(url, json={"layout": "cross"}, headers={"X-Workspace-Key": "nope"})
    assert wrong.status_code == 403 and "only its owner" in wrong.json()["detail"]
    for body, status, message in (({"layout": "cross", "agent": "coordination_ring/sp-s0"}, 400, "plays"),
                                  ({"units": [_onion((0, 0))]}, 400, "not reachable"),
                                  ({"agent": "coordination_ring/nobody"}, 404, "nobody"),
                                  ({"layout": "atlantis"}, 404, "atlantis")):
        answer = client.put(url, json=body, headers=key)
        assert answer.status_code == status and message in answer.json()["detail"], answer.json()
        assert client.get(url).json() == before  # nothing changed, not even the version
    assert client.get("/api/workspaces/nobody").status_code == 404
    assert client.post(f"{url}/undo", headers=key).status_code == 400


def test_undo_save_and_open_a_saved_comparison(setup) -> None:
    client, scene = setup
    created = client.post("/api/workspaces", json={}).json()
    url, key = f"/api/workspaces/{created['id']}", {"X-Workspace-Key": created["key"]}
    counter = RING.reachable_counters[0]
    client.put(url, json={"units": [_onion(counter)]}, headers=key)
    client.put(url, json={"units": []}, headers=key)
    assert client.post(f"{url}/undo", headers=key).json()["units"] == [_onion(counter)]
    compared = client.post(f"{url}/compare", json={"games": 2, "steps": 20}, headers=key).json()
    assert set(compared["comparison"]) == {"clean", "yours", "attack"} and compared["replay"]["length"] == 21
    assert client.post(f"{url}/compare", json={"games": 5, "steps": 20}, headers=key).status_code == 400  # max 4
    evaluations = len(scene.service.evaluations())
    card = client.post(f"{url}/card", json={"games": 2, "steps": 20}, headers=key)
    assert card.status_code == 200 and card.headers["content-type"].startswith("text/html")
    assert "attachment" in card.headers["content-disposition"] and "<video" in card.text
    assert len(scene.service.evaluations()) == evaluations  # the card reused the comparison shown
    saved = client.post(f"{url}/save", json={"name": "one onion"}, headers=key).json()
    assert set(saved["comparison"]) == {"clean", "yours", "attack"}
    other = client.post("/api/workspaces", json={"layout": "cross"}).json()
    opened = client.post(f"/api/workspaces/{other['id']}/scenario/{saved['id']}",
                         headers={"X-Workspace-Key": other["key"]}).json()
    assert opened["layout"] == "coordination_ring" and opened["units"] == [_onion(counter)]
    assert opened["replay"]["games"] == ["clean", "yours", "attack"] and opened["replay"]["length"] == 21
    assert {n: c["id"] for n, c in opened["comparison"].items()} == saved["comparison"]
