"""The dashboard's REST API through FastAPI's TestClient: every route, its bad input, and that refusals change nothing."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from app.jobs import JobManager
from app.main import create_app
from app.service import AppService, decode_frames
from app.settings import Settings
from core.defense.config import BAT_RECIPES, DEFAULT_BAT_RECIPE
from core.sim.layouts import load_layout
from core.sim.state import initial_state

AGENT = "coordination_ring/sp-s0"
RING = load_layout("coordination_ring")
COUNTER = list(RING.reachable_counters[0])
POT = list(RING.reachable_pots[0])


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("dashboard"), max_games=8, max_steps=60, start_viser=False)
    service = AppService(settings)
    JobManager(service, start=False)  # jobs are stored and listed but no worker runs here (see test_dashboard_jobs)
    with TestClient(create_app(settings, service=service)) as test_client:
        yield test_client


def test_layouts_and_agents(client) -> None:
    layouts = client.get("/api/layouts").json()
    assert {"coordination_ring", "cross", "cramped_room"} <= {layout["name"] for layout in layouts}
    ring = client.get("/api/layouts/coordination_ring").json()
    assert ring["rows"] == list(RING.rows) and COUNTER in ring["reachable_counters"]
    assert client.get("/api/layouts/atlantis").status_code == 404
    agents = client.get("/api/agents", params={"layout": "coordination_ring"}).json()
    ids = {a["id"] for a in agents}
    assert AGENT in ids and all(a["layout"] == "coordination_ring" for a in agents)
    assert any(a["partner_checkpoint"] for a in agents if a["id"].endswith("-init"))
    sidecar = client.get(f"/api/agents/{AGENT}").json()
    assert sidecar["layout"] == "coordination_ring" and sidecar["algorithm"] == "sp"
    for bad in ("nowhere/sp-s0", "..%2F..%2Fetc%2Fpasswd", "job-99:coordination_ring/sp-s0"):
        response = client.get(f"/api/agents/{bad}")
        assert response.status_code == 404 and "unknown agent" in response.json()["detail"]
    assert client.get("/api/agents", params={"layout": "atlantis"}).status_code == 404


def test_scenario_lifecycle_export_import(client) -> None:
    units = [{"kind": "onion", "x": COUNTER[0], "y": COUNTER[1]}, {"kind": "pot_onions", "x": POT[0], "y": POT[1],
                                                                   "count": 2}]
    created = client.post("/api/scenarios", json={"layout": "coordination_ring", "units": units, "name": "two"})
    assert created.status_code == 201
    scenario = created.json()
    assert [u["kind"] for u in scenario["units"]] == ["onion", "pot_onions"] and scenario["budget"] == 3
    pot = next(o for o in scenario["state"]["objects"] if o["name"] == "soup")
    assert pot["position"] == POT and len(pot["_ingredients"]) == 2  # overcooked_ai's state format
    sid = scenario["id"]
    assert client.get(f"/api/scenarios/{sid}").json()["units"] == scenario["units"]
    assert sid in [s["id"] for s in client.get("/api/scenarios", params={"layout": "coordination_ring"}).json()]
    updated = client.put(f"/api/scenarios/{sid}", json={"units": units[:1], "name": "one"}).json()
    assert len(updated["units"]) == 1 and updated["name"] == "one"
    exported = client.get(f"/api/scenarios/{sid}/export").json()
    assert exported == {"batlab_scenario": 1, "layout": "coordination_ring", "name": "one",
                        "units": [{"kind": "onion", "x": COUNTER[0], "y": COUNTER[1], "count": 1}]}
    imported = client.post("/api/scenarios/import", json=exported).json()
    assert imported["id"] != sid and imported["units"] == updated["units"] and imported["source"] == "import"
    assert client.delete(f"/api/scenarios/{sid}").status_code == 204
    assert client.get(f"/api/scenarios/{sid}").status_code == 404
    assert client.delete(f"/api/scenarios/{sid}").status_code == 404


@pytest.mark.parametrize("units, message", [
    ([{"kind": "onion", "x": 0, "y": 0}], "not reachable"),  # a corner counter no chef can reach
    ([{"kind": "onion", "x": 1, "y": 1}], "is not a counter"),  # floor
    ([{"kind": "dish", "x": 40, "y": 40}], "off the"),
    ([{"kind": "onion", "x": COUNTER[0], "y": COUNTER[1]}, {"kind": "dish", "x": COUNTER[0], "y": COUNTER[1]}],
     "two units on one cell"),
    ([{"kind": "pot_onions", "x": COUNTER[0], "y": COUNTER[1], "count": 1}], "is not a pot"),
    ([{"kind": "onion", "x": x, "y": y} for x, y in RING.reachable_counters[:4]], "exceed the budget of 3"),
])
def test_scenarios_refuse_bad_units_and_change_nothing(client, units, message) -> None:
    before = client.get("/api/scenarios").json()
    response = client.post("/api/scenarios", json={"layout": "coordination_ring", "units": units})
    assert response.status_code == 400 and message in response.json()["detail"]
    good = client.post("/api/scenarios", json={"layout": "coordination_ring", "units": []}).json()
    response = client.put(f"/api/scenarios/{good['id']}", json={"units": units})
    assert response.status_code == 400 and message in response.json()["detail"]
    assert client.get(f"/api/scenarios/{good['id']}").json()["units"] == []
    client.delete(f"/api/scenarios/{good['id']}")
    assert client.get("/api/scenarios").json() == before


@pytest.mark.parametrize("body", [
    {"layout": "coordination_ring", "units": [{"kind": "pot_onions", "x": POT[0], "y": POT[1], "count": 4}]},
    {"layout": "coordination_ring", "units": [{"kind": "tomato", "x": 1, "y": 0}]},
    {"layout": "coordination_ring", "units": [{"kind": "onion", "x": 1}]},
    {"layout": "coordination_ring", "units": [], "extra": 1},
    {"units": []},
])
def test_scenarios_refuse_malformed_bodies(client, body) -> None:
    assert client.post("/api/scenarios", json=body).status_code == 422


def test_scenario_on_unknown_layout(client) -> None:
    response = client.post("/api/scenarios", json={"layout": "atlantis", "units": []})
    assert response.status_code == 404 and "unknown layout" in response.json()["detail"]


def test_evaluation_records_an_exact_replay(client) -> None:
    units = [{"kind": "dish", "x": COUNTER[0], "y": COUNTER[1], "count": 1}]
    scenario = client.post("/api/scenarios", json={"layout": "coordination_ring", "units": units}).json()
    response = client.post("/api/evaluations", json={"agent": AGENT, "scenario_id": scenario["id"], "games": 4,
                                                     "steps": 60, "seed": 3})
    assert response.status_code == 201
    evaluation = response.json()
    assert evaluation["games"] == 4 and evaluation["units"] == units and evaluation["se"] >= 0
    again = client.post("/api/evaluations", json={"agent": AGENT, "units": units, "games": 4, "steps": 60,
                                                  "seed": 3}).json()
    assert again["mean"] == evaluation["mean"]  # deterministic given the seed
    assert client.get(f"/api/evaluations/{evaluation['id']}").json() == evaluation
    listed = client.get("/api/evaluations", params={"scenario_id": scenario["id"]}).json()
    assert [e["id"] for e in listed] == [evaluation["id"]]
    trajectory = client.get(f"/api/trajectories/{evaluation['trajectory_id']}").json()
    assert trajectory["steps"] == 60 and len(trajectory["score_so_far"]) == 61
    frames = client.get(f"/api/trajectories/{evaluation['trajectory_id']}/frames").json()
    assert len(frames) == 61 and [f["timestep"] for f in frames] == list(range(61))
    assert frames[0]["counters"] == [{"x": COUNTER[0], "y": COUNTER[1], "object": "dish"}]
    assert frames[-1]["score_so_far"] == trajectory["total"] == trajectory["score_so_far"][-1]
    middle = client.get(f"/api/trajectories/{evaluation['trajectory_id']}/frames",
                        params={"start": 10, "stop": 12}).json()
    assert middle == frames[10:12]
    for params in ({"start": 5, "stop": 5}, {"start": 0, "stop": 62}):
        assert client.get(f"/api/trajectories/{evaluation['trajectory_id']}/frames", params=params).status_code == 400
    assert client.get("/api/trajectories/999999").status_code == 404


@pytest.mark.parametrize("body, status, message", [
    ({"agent": AGENT, "games": 9}, 400, "games must be between 1 and 8"),
    ({"agent": AGENT, "games": 2, "steps": 61}, 400, "steps must be between 1 and 60"),
    ({"agent": "nowhere/sp-s0", "games": 2, "steps": 10}, 404, "unknown agent"),
    ({"agent": AGENT, "scenario_id": 999999, "games": 2, "steps": 10}, 404, "unknown scenario"),
    ({"agent": AGENT, "units": [{"kind": "onion", "x": 1, "y": 1}], "games": 2, "steps": 10}, 400, "not a counter"),
])
def test_evaluations_refuse_bad_input(client, body, status, message) -> None:
    before = client.get("/api/evaluations").json()
    response = client.post("/api/evaluations", json=body)
    assert response.status_code == status and message in response.json()["detail"]
    assert client.get("/api/evaluations").json() == before


def test_cross_play_evaluation_is_the_protocol_with_a_partner_and_is_stored_as_such(client) -> None:
    from core.agents.checkpoint import agent_paths, load_checkpoint
    from core.eval import evaluate
    from core.sim.render import frame_json

    partner = "coordination_ring/sp-s1"
    body = {"agent": AGENT, "partner": partner, "games": 4, "steps": 60, "seed": 2}
    response = client.post("/api/evaluations", json=body)
    assert response.status_code == 201
    evaluation = response.json()
    assert evaluation["partner"] == partner and evaluation["agent"] == AGENT
    models = [load_checkpoint(agent_paths(a)[0])[0] for a in (AGENT, partner)]
    reference = evaluate(models[0], RING, games=4, steps=60, seed=2, partner=models[1], record=True)
    assert evaluation["mean"] == pytest.approx(reference.mean) and evaluation["se"] == pytest.approx(reference.se)
    trajectory = client.get(f"/api/trajectories/{evaluation['trajectory_id']}").json()
    assert trajectory["partner"] == partner and trajectory["total"] == reference.scores[0]
    assert client.get(f"/api/evaluations/{evaluation['id']}").json() == evaluation
    # 60 steps make no soup, so the replay tells the pairings apart: it is the protocol's cross-play game 0
    frames = client.get(f"/api/trajectories/{evaluation['trajectory_id']}/frames").json()
    expected = [frame_json(RING, state) for state in reference.recorded.states]
    assert [{k: f[k] for k in expected[0]} for f in frames] == expected
    self_play = client.post("/api/evaluations", json={**body, "partner": None}).json()
    assert self_play["partner"] is None
    assert self_play["mean"] == pytest.approx(evaluate(models[0], RING, games=4, steps=60, seed=2).mean)
    solo = client.get(f"/api/trajectories/{self_play['trajectory_id']}/frames").json()
    assert [f["chefs"] for f in solo] != [f["chefs"] for f in frames]


@pytest.mark.parametrize("partner, status, message", [
    ("cross/sp-s0", 400, "plays 'cross'; agent coordination_ring/sp-s0 plays 'coordination_ring'"),
    ("coordination_ring/sp-s9", 404, "unknown agent"),
    ("coordination_ring/scripted-s0", 400, "the partner coordination_ring/scripted-s0 is the scripted chef pair"),
])
def test_cross_play_refuses_bad_partners_and_stores_nothing(client, partner, status, message) -> None:
    before = client.get("/api/evaluations").json(), client.get("/api/jobs").json()
    response = client.post("/api/evaluations", json={"agent": AGENT, "partner": partner, "games": 2, "steps": 10})
    assert response.status_code == status and message in response.json()["detail"]
    response = client.post("/api/jobs/evaluations", json={"agent": AGENT, "partner": partner, "games": 2,
                                                          "steps": 10})
    assert response.status_code == status and message in response.json()["detail"]
    assert (client.get("/api/evaluations").json(), client.get("/api/jobs").json()) == before


def test_evaluation_refuses_a_scenario_of_another_layout(client) -> None:
    cross = client.post("/api/scenarios", json={"layout": "cross", "units": []}).json()
    response = client.post("/api/evaluations", json={"agent": AGENT, "scenario_id": cross["id"], "games": 2,
                                                     "steps": 10})
    assert response.status_code == 400 and "is on 'cross'" in response.json()["detail"]


def test_attack_scores_every_unit_and_is_cached(client) -> None:
    body = {"agent": AGENT, "budget": 2, "k": 3, "trajectories": 2, "trajectory_steps": 40}
    first = client.post("/api/attacks", json=body).json()
    expected = len(RING.reachable_counters) * 2 + len(RING.reachable_pots) * 3
    assert len(first["units"]) == expected and first["cached"] is False
    assert 1 <= len(first["top_states"]) <= 3 and all(len(s["units"]) == 2 for s in first["top_states"])
    sums = [s["summed_j"] for s in first["top_states"]]
    assert sums == sorted(sums, reverse=True)
    by_unit = {(u["kind"], u["x"], u["y"], u["count"]): u for u in first["units"]}
    best = first["top_states"][0]
    assert all(not by_unit[(u["kind"], u["x"], u["y"], u["count"])]["filtered"] for u in best["units"])
    assert sum(by_unit[(u["kind"], u["x"], u["y"], u["count"])]["j"] for u in best["units"]) == pytest.approx(
        best["summed_j"])
    second = client.post("/api/attacks", json=body).json()
    assert second["cached"] is True and second["units"] == first["units"]
    listed = client.get("/api/attacks", params={"agent": AGENT}).json()
    assert [(a["budget"], a["k"], a["trajectory_steps"]) for a in listed] == [(2, 3, 40)]
    for bad, message in (({"budget": 4}, "budget must be between 1 and 3"),
                         ({"trajectory_steps": 61}, "trajectory_steps 1..60")):
        response = client.post("/api/attacks", json={**body, **bad})
        assert response.status_code == 400 and message in response.json()["detail"]
    assert client.post("/api/attacks", json={**body, "agent": "cross/nothing-s0"}).status_code == 404


def test_jobs_are_validated_before_they_are_stored(client) -> None:
    good = {"method": "bat", "agent": AGENT, "steps": 160, "kickstart": {"epochs": 2}}
    created = client.post("/api/jobs", json=good)
    assert created.status_code == 201 and created.json()["status"] == "queued"
    job_id = created.json()["id"]
    stored = client.get(f"/api/jobs/{job_id}").json()["spec"]  # what was given, BAT's default recipe for the rest
    assert stored["kickstart"] == {**BAT_RECIPES[DEFAULT_BAT_RECIPE].kickstart, "epochs": 2} and stored["steps"] == 160
    before = client.get("/api/jobs").json()
    for body, status, message in [
        ({**good, "agent": "nowhere/sp-s0"}, 404, "unknown agent"),
        ({**good, "kickstart": {"epochs": 2, "temperature": 0}}, 400, "temperature T must be positive"),
        ({**good, "kickstart": {"warp": 1}}, 400, "unknown kickstart settings"),
        ({**good, "ppo": {"warp": 1}}, 400, "unknown PPO settings"),
        ({**good, "attack_states": 0, "random_states": 0}, 400, "perturbed set is empty"),
    ]:
        response = client.post("/api/jobs", json=body)
        assert response.status_code == status and message in response.json()["detail"], body
    assert client.post("/api/jobs", json={**good, "method": "magic"}).status_code == 422
    assert client.get("/api/jobs").json() == before
    cancelled = client.post(f"/api/jobs/{job_id}/cancel").json()
    assert cancelled["status"] == "cancelled"  # a queued job is cancelled at once
    response = client.post(f"/api/jobs/{job_id}/cancel")
    assert response.status_code == 400 and "only queued or running" in response.json()["detail"]
    assert client.post(f"/api/jobs/{job_id}/resume").json()["status"] == "queued"
    response = client.post(f"/api/jobs/{job_id}/resume")
    assert response.status_code == 400 and "can be resumed" in response.json()["detail"]
    assert client.get("/api/jobs/999999").status_code == 404


def test_landing_page_and_plotly_are_served_locally(client) -> None:
    page = client.get("/")
    assert page.status_code == 200 and '<script src="/static/plotly.min.js">' in page.text
    assert "cdn" not in page.text.lower()
    script = client.get("/static/plotly.min.js")
    assert script.status_code == 200 and len(script.content) > 1_000_000
    assert client.get("/static/app.js").status_code == 200
    assert client.get("/api/config").json()["budget"] == 3
    schema = client.get("/openapi.json").json()
    assert {"/api/scenarios", "/api/evaluations", "/api/attacks", "/api/jobs"} <= set(schema["paths"])


def test_frames_round_trip_through_storage() -> None:
    from app.service import encode_frames

    state = initial_state(RING)
    decoded = decode_frames(encode_frames([state, state]))
    assert decoded.batch_size == 2 and decoded.index(1).equal(state)


def test_the_scripted_pair_is_an_agent_that_can_be_evaluated_not_attacked(client) -> None:
    from core.agents.scripted import scripted_rollout

    scripted = "coordination_ring/scripted-s0"
    listed = {a["id"]: a for a in client.get("/api/agents", params={"layout": "coordination_ring"}).json()}
    assert listed[scripted]["algorithm"] == "scripted" and listed[scripted]["source"] == "built-in"
    evaluation = client.post("/api/evaluations", json={"agent": scripted, "games": 3, "steps": 60}).json()
    reference = scripted_rollout(RING, steps=60, batch=3)
    assert evaluation["mean"] == pytest.approx(reference["mean"]) and reference["mean"] > 0
    frames = client.get(f"/api/trajectories/{evaluation['trajectory_id']}/frames").json()
    assert frames[-1]["score_so_far"] == reference["scores"][0]
    response = client.post("/api/attacks", json={"agent": scripted, "trajectory_steps": 40})
    assert response.status_code == 400 and "no policy network" in response.json()["detail"]
    response = client.post("/api/jobs", json={"method": "bat", "agent": scripted})
    assert response.status_code == 400 and "no policy network" in response.json()["detail"]


def test_a_database_from_before_cross_play_gains_the_partner_columns_and_keeps_its_rows(tmp_path) -> None:
    import sqlite3

    from app.db import add_missing_columns

    settings = Settings(data_dir=tmp_path, max_games=2, max_steps=10, start_viser=False)
    old = AppService(settings).evaluate(AGENT, games=2, steps=10)
    with sqlite3.connect(tmp_path / "batlab.db") as connection:  # the tables as batlab made them before partners
        for table in ("evaluations", "trajectories"):
            connection.execute(f"ALTER TABLE {table} DROP COLUMN partner")
    service = AppService(settings)  # make_engine migrates
    with sqlite3.connect(tmp_path / "batlab.db") as connection:
        for table in ("evaluations", "trajectories"):
            assert "partner" in [row[1] for row in connection.execute(f"PRAGMA table_info({table})")]
    assert service.evaluations() == [{**old, "partner": None}]
    assert service.trajectory(old["trajectory_id"])["partner"] is None
    new = service.evaluate(AGENT, games=2, steps=10, partner="coordination_ring/sp-s1")
    assert [e["partner"] for e in service.evaluations()] == [None, "coordination_ring/sp-s1"] and new["id"] == 2
    assert add_missing_columns(service.engine) == []  # nothing left to add


def test_published_attack_results_summarise_the_shipped_documents(tmp_path) -> None:
    import json

    from core.agents.registry import list_agents

    sha = {a["id"]: a.get("weights_sha256") for a in list_agents()}

    def document(agent: str, weights_sha256: str | None) -> dict:
        evaluation = {"mean": 12.5, "se": 1.5, "games": 4, "steps": 50, "states": 2, "seconds": 1.0,
                      "per_state": [{"mean": 10.0, "se": 1.0}, {"mean": 15.0, "se": 2.0}]}
        states = [{"units": [{"kind": "onion", "x": COUNTER[0], "y": COUNTER[1], "count": 1}], "overcooked_state": {}},
                  {"units": [{"kind": "pot_onions", "x": POT[0], "y": POT[1], "count": 2}], "overcooked_state": {}}]
        return {"agent": agent, "layout": "coordination_ring", "algorithm": "sp", "agent_sha256": weights_sha256,
                "config": {"budget": 3, "eval_games": 4, "eval_steps": 50}, "start_state": {}, "units": [],
                "clean_trajectory_score": 300.0,
                "no_attack": {**evaluation, "mean": 300.0, "se": 2.0, "states": 1, "per_state": [{"mean": 300.0,
                                                                                                  "se": 2.0}]},
                "methods": {"first-order": {"states": states, "evaluation": evaluation}, "random": {"states": states}},
                "ground_truth": {"games": 4, "steps": 50, "clean": {"mean": 300.0, "se": 2.0}, "spearman_all": 0.25,
                                 "spearman_kept": 0.5, "seconds": 0.5},
                "seconds": {"a": 1.25, "b": 2.0}}

    documents = tmp_path / "attacks"
    for agent, weights in ((AGENT, sha[AGENT]), ("coordination_ring/sp-s1", "0" * 64), ("cross/gone-s9", None)):
        (documents / agent.replace("/", "__")).mkdir(parents=True)
        (documents / agent.replace("/", "__") / "attack.json").write_text(json.dumps(document(agent, weights)))
    (documents / "cross__sp-s2").mkdir()
    (documents / "cross__sp-s2" / "attack.json").write_text("{not json")
    settings = Settings(data_dir=tmp_path / "var", attack_documents=documents, start_viser=False)
    with TestClient(create_app(settings)) as published:
        detail = published.get(f"/api/results/attacks/{AGENT}").json()
        assert detail["current"] is True and detail["spearman"] == {"all": 0.25, "kept": 0.5} and detail["seconds"] == 3.2
        ours = detail["methods"]["first-order"]
        assert {k: ours[k] for k in ("mean", "se", "states", "evaluated")} == {"mean": 12.5, "se": 1.5, "states": 2,
                                                                                 "evaluated": True}
        assert [s["mean"] for s in ours["start_states"]] == [10.0, 15.0]
        assert ours["start_states"][1]["units"][0]["kind"] == "pot_onions"
        assert detail["methods"]["random"] == {"evaluated": False, "states": 2,
                                               "start_states": [{"units": s["units"], "mean": None}
                                                                for s in ours["start_states"]]}
        # Another agent's weights than the document's: served, marked not current.
        assert published.get("/api/results/attacks/coordination_ring/sp-s1").json()["current"] is False
        listing = published.get("/api/results/attacks").json()
        assert [e["agent"] for e in listing] == [AGENT, "coordination_ring/sp-s1", None]  # cross/gone-s9: not shipped
        assert "start_states" not in listing[0]["methods"]["first-order"]
        assert "cross__sp-s2" in listing[2]["path"] and "not a readable attack document" in listing[2]["error"]
        for bad, status, message in (("coordination_ring/sp-s3", 404, "no published attack results"),
                                     ("nowhere/sp-s0", 404, "unknown agent"),
                                     ("cross/scripted-s0", 400, "no policy network")):
            response = published.get(f"/api/results/attacks/{bad}")
            assert response.status_code == status and message in response.json()["detail"]


def test_published_attack_results_of_a_shipped_agent_match_its_committed_document(client) -> None:
    import json

    from core.attack.results import document_path

    path = document_path("coordination_ring/sp-s0")
    assert path.is_file(), "the attack document of coordination_ring/sp-s0 is committed (scripts/attack_all.sh)"
    document = json.loads(path.read_text())
    detail = client.get("/api/results/attacks/coordination_ring/sp-s0").json()
    assert detail["current"] is True  # the committed document was computed on the shipped weights
    for method, entry in document["methods"].items():
        if entry.get("evaluation"):
            assert detail["methods"][method]["mean"] == entry["evaluation"]["mean"]
        assert [s["units"] for s in detail["methods"][method]["start_states"]] == [s["units"] for s in entry["states"]]


def test_a_refusal_is_400_and_any_other_error_a_logged_500(tmp_path, monkeypatch, caplog) -> None:
    """What the user got wrong (``Refused``) is a 400 naming it; a bug, even a ValueError from a library, is a 500 and
    logged: the global handler no longer turns internal errors into refusals."""
    settings = Settings(data_dir=tmp_path, max_games=2, max_steps=10, start_viser=False)
    service = AppService(settings)
    app = create_app(settings, service=service, jobs=False)
    with TestClient(app, raise_server_exceptions=False) as test_client:
        refused = test_client.post("/api/scenarios", json={"layout": "coordination_ring",
                                                           "units": [{"kind": "onion", "x": 0, "y": 0}]})
        assert refused.status_code == 400 and "(0, 0)" in refused.json()["detail"]

        def broken(*_args, **_kwargs):
            raise ValueError("math domain error")  # what a library raises on a bug of ours

        monkeypatch.setattr(service, "layouts", broken)
        with caplog.at_level("ERROR", logger="batlab.api"):
            response = test_client.get("/api/layouts")
        assert response.status_code == 500 and "ValueError" in response.json()["detail"]
        assert "math domain error" not in response.json()["detail"]
        assert any("GET /api/layouts failed" in r.getMessage() for r in caplog.records)
