"""What a newcomer meets first, through FastAPI's TestClient: the API docs need nothing from outside the server, and a
JSON body with NaN/Infinity is refused with a message about the input and where it is."""

from __future__ import annotations

import json
import re

import pytest
from fastapi.testclient import TestClient

from app.jobs import JobManager
from app.main import create_app
from app.service import AppService
from app.settings import Settings
from app.strict_json import non_finite_path
from core.sim.layouts import load_layout

COUNTER = list(load_layout("coordination_ring").reachable_counters[0])


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("polish"), max_games=4, max_steps=20, start_viser=False)
    service = AppService(settings)
    JobManager(service, start=False)  # jobs are stored, none runs
    with TestClient(create_app(settings, service=service)) as test_client:
        yield test_client


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_api_docs_load_everything_from_this_server(client, page) -> None:
    response = client.get(page)
    assert response.status_code == 200
    html = response.text
    assert not re.findall(r"https?://", html)  # no CDN, no web font: the page works offline
    assets = re.findall(r"""(?:src|href)\s*=\s*["']([^"']+)["']""", html)
    scripts = [a for a in assets if a.endswith(".js")]
    assert scripts and all(a.startswith("/") for a in assets)
    for asset in assets:
        served = client.get(asset)
        assert served.status_code == 200 and len(served.content) > 1000, asset
    for script in scripts:
        assert "javascript" in client.get(script).headers["content-type"]
    spec = re.search(r"""(?:url:\s*|spec-url=)["']([^"']+)["']""", html).group(1)
    assert client.get(spec).json()["info"]["title"] == "batlab"


def _state(client) -> tuple[int, int, int]:
    return (len(client.get("/api/scenarios").json()), len(client.get("/api/evaluations").json()),
            len(client.get("/api/jobs").json()))


@pytest.mark.parametrize(("method", "path", "body", "problem", "where"), [
    ("POST", "/api/scenarios", '{"layout": "coordination_ring", "units": [{"kind": "onion", "x": NaN, "y": 1}]}',
     "NaN is not valid JSON", "at units.0.x"),
    ("POST", "/api/evaluations", '{"agent": "coordination_ring/sp-s0", "games": Infinity}',
     "Infinity is not valid JSON", "at games"),
    ("POST", "/api/evaluations", ('{"agent": "coordination_ring/sp-s0", "units": [{"kind": "dish", "x": 1, '
                                  '"y": -Infinity}], "games": 2}'), "-Infinity is not valid JSON", "at units.0.y"),
    # a free-form field: pydantic would have let this NaN through to the trainer
    ("POST", "/api/jobs/train", '{"layout": "coordination_ring", "ppo": {"learning_rate": NaN}}',
     "NaN is not valid JSON", "at ppo.learning_rate"),
    ("PUT", "/api/scenarios/{id}", '{"units": [], "name": NaN}', "NaN is not valid JSON", "at name"),
    ("POST", "/api/evaluations", "NaN", "NaN is not valid JSON", "at the top level"),
    ("POST", "/api/evaluations", '{"agent": "coordination_ring/sp-s0", "games": 1e999}',
     "1e999 is out of a number's range", "at games"),
])
def test_nan_in_a_json_body_names_the_input_and_changes_nothing(client, method, path, body, problem, where) -> None:
    scenario = client.post("/api/scenarios", json={"layout": "coordination_ring", "name": "kept"}).json()
    before = _state(client)
    response = client.request(method, path.format(id=scenario["id"]), content=body,
                              headers={"Content-Type": "application/json; charset=utf-8"})
    assert response.status_code == 400
    detail = response.json()["detail"]
    assert detail.startswith(f"request body: {problem} ({where})"), detail
    assert "Out of range float" not in detail
    assert _state(client) == before
    assert client.get(f"/api/scenarios/{scenario['id']}").json()["name"] == "kept"


def test_other_bodies_pass_through_unchanged(client) -> None:
    # The same body with a number is accepted; a broken one still gets FastAPI's JSON decode error; a string that
    # spells NaN is data, not a constant.
    body = json.dumps({"layout": "coordination_ring", "units": [{"kind": "onion", "x": COUNTER[0], "y": COUNTER[1]}],
                       "name": "NaN"})
    created = client.post("/api/scenarios", content=body, headers={"Content-Type": "application/json"})
    assert created.status_code == 201 and created.json()["name"] == "NaN"
    broken = client.post("/api/scenarios", content='{"layout": ', headers={"Content-Type": "application/json"})
    assert broken.status_code == 422 and broken.json()["detail"][0]["type"] == "json_invalid"


def test_non_finite_path_walks_objects_and_lists() -> None:
    assert non_finite_path(b'{"a": [1, {"b": 2.5}, {"c": [3, Infinity]}], "d": NaN}') == (
        "Infinity is not valid JSON", "at a.2.c.1")
    assert non_finite_path(b'{"a": [1.5, -2e3, 1e308]}') is None
    assert non_finite_path(b'{"a": 1') is None and non_finite_path(b"\xff") is None
