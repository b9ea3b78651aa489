"""Access (app/access.py): the token required off loopback, the read-only demo mode refusing every mutating route
(listed from the OpenAPI schema, so a new route is covered without touching this file), the body cap, closed CORS,
and names that look like paths."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from app.access import READ_ONLY_ALLOWED, decide_access, is_loopback, read_only_allows, scene_token
from app.main import create_app
from app.settings import Settings

TOKEN = "t" * 24


def _client(tmp_path, **settings) -> TestClient:
    return TestClient(create_app(Settings(data_dir=tmp_path, start_viser=False, **settings), jobs=False))


def _mutating_routes(client: TestClient) -> list[tuple[str, str]]:
    """Every POST/PUT/PATCH/DELETE of the schema, its path parameters filled with a placeholder."""
    routes = []
    for path, operations in client.app.openapi()["paths"].items():
        for method in operations:
            if method.upper() in ("POST", "PUT", "PATCH", "DELETE"):
                routes.append((method.upper(), re.sub(r"\{[^}]+\}", "x1", path)))
    return routes


def test_only_loopback_is_open_without_a_token() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4") and not is_loopback("example.org")
    assert decide_access("127.0.0.1", token=None, read_only=False).token is None
    generated = decide_access("0.0.0.0", token=None, read_only=False)
    assert generated.generated and len(generated.token) >= 24
    assert decide_access("0.0.0.0", token=None, read_only=False).token != generated.token  # one per start
    assert decide_access("0.0.0.0", token=None, read_only=True).token is None
    assert decide_access("0.0.0.0", token=TOKEN, read_only=False).token == TOKEN
    with pytest.raises(ValueError, match="at least 16"):
        decide_access("0.0.0.0", token="short", read_only=False)


def test_off_loopback_every_api_call_needs_the_token_and_a_refusal_changes_nothing(tmp_path) -> None:
    client = _client(tmp_path, host="0.0.0.0", token=TOKEN)
    assert client.get("/").status_code == 200  # the page itself holds no data
    for headers in ({}, {"Authorization": "Bearer wrong-token-of-some-length"}, {"Authorization": f"Basic {TOKEN}"}):
        response = client.get("/api/agents", headers=headers)
        assert response.status_code == 401 and "token" in response.json()["detail"]
        assert response.headers["www-authenticate"] == "Bearer"
    good = {"Authorization": f"Bearer {TOKEN}"}
    assert client.get("/api/agents", headers=good).status_code == 200
    assert client.get(f"/api/agents?token={TOKEN}").status_code == 200  # a download link carries it so
    body = {"name": "mine", "layout": "coordination_ring", "units": []}
    assert client.post("/api/scenarios", json=body).status_code == 401
    assert client.get("/api/scenarios", headers=good).json() == []
    with pytest.raises(WebSocketDisconnect) as refused, client.websocket_connect("/api/play"):
        pass
    assert refused.value.code == 4401
    with client.websocket_connect(f"/api/play?token={TOKEN}"):
        pass


def test_read_only_mode_refuses_every_mutating_route_but_the_explorers(tmp_path) -> None:
    client = _client(tmp_path, host="0.0.0.0", read_only=True)
    routes = _mutating_routes(client)
    assert len(routes) >= 30
    refused = [(m, p) for m, p in routes if not read_only_allows(m, p)]
    assert {("POST", "/api/jobs"), ("POST", "/api/agents/import"), ("DELETE", "/api/scenarios/x1"),
            ("POST", "/api/workspaces/x1/save"), ("POST", "/api/layouts/import")} <= set(refused)
    for method, path in refused:
        response = client.request(method, path, json={})
        assert response.status_code == 403, (method, path, response.status_code)
        assert "read-only demo mode" in response.json()["detail"]
    for method, path in routes:
        if read_only_allows(method, path):
            assert client.request(method, path, json={}).status_code not in (401, 403), (method, path)
    assert client.get("/api/scenarios").json() == [] and client.get("/api/agents").status_code == 200
    assert client.get("/api/config").json()["read_only"] is True
    # Small evaluations only.
    big = client.post("/api/evaluations", json={"agent": "coordination_ring/sp-s0", "games": 100, "steps": 400})
    assert big.status_code == 422 or big.status_code == 400
    # The presenter's token opens everything.
    presenter = _client(tmp_path / "p", host="0.0.0.0", read_only=True, token=TOKEN)
    response = presenter.post("/api/scenarios", json={}, headers={"Authorization": f"Bearer {TOKEN}"})
    assert response.status_code not in (401, 403)
    assert presenter.post("/api/scenarios", json={}).status_code == 403
    assert len(READ_ONLY_ALLOWED) < len(routes) / 2


def test_bodies_over_the_cap_are_refused_unread(tmp_path) -> None:
    client = _client(tmp_path, max_request_bytes=4096)
    response = client.post("/api/layouts/validate", content=b"{" + b" " * 10_000 + b"}",
                           headers={"Content-Type": "application/json"})
    assert response.status_code == 413 and "4,096" in response.json()["detail"]

    def chunks():  # no Content-Length: counted as it streams
        for _ in range(10):
            yield b" " * 1000

    streamed = client.post("/api/layouts/validate", content=chunks(), headers={"Content-Type": "application/json"})
    assert streamed.status_code == 413
    assert client.post("/api/layouts/validate", json={"grid": "XXX"}).status_code != 413


def test_cors_is_closed_unless_origins_are_named(tmp_path) -> None:
    origin = {"Origin": "http://elsewhere.example"}
    closed = _client(tmp_path, host="127.0.0.1")
    assert "access-control-allow-origin" not in closed.get("/api/agents", headers=origin).headers
    opened = _client(tmp_path / "o", cors_origins=["http://elsewhere.example"])
    assert opened.get("/api/agents", headers=origin).headers["access-control-allow-origin"] == origin["Origin"]


@pytest.mark.parametrize("name", ["../../etc/passwd", "..%2F..%2Fetc%2Fpasswd", "/etc/passwd", "a/../../b",
                                  "..\\\\..\\\\x", "coordination_ring/../../../x"])
def test_names_that_look_like_paths_are_refused_not_opened(tmp_path, name: str) -> None:
    client = _client(tmp_path)
    for path in (f"/api/agents/{name}", f"/api/layouts/{name}", f"/api/results/attacks/{name}"):
        assert client.get(path).status_code in (400, 404, 422), path
    for body in ({"agent": name, "games": 2, "steps": 10}, {"agent": "coordination_ring/sp-s0", "layout": name}):
        response = client.post("/api/evaluations", json=body)
        assert response.status_code in (400, 404, 422), (body, response.status_code)
        assert response.json()["detail"]  # a reason, not a file's contents or a crash


def test_scene_token_is_read_from_the_websocket_path() -> None:
    assert scene_token(f"/w/abc/key?token={TOKEN}") == TOKEN
    assert scene_token("/w/abc/key") is None and scene_token("/f/x?other=1&token=") == ""
    assert scene_token("/w/a/b?token=a%2Bb%3D") == "a+b="  # as the page's encodeURIComponent sends it
