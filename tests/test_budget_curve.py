"""Budget curves: the exhaustive optimum never rises with the budget (on a tiny kitchen, against an agent whose weak
spot is known), a curve's epsilon = 0 point is the clean evaluation and its other points are the attack engine's,
the unit scores are computed once for every budget (in the curve and in the dashboard's attack cache), and the
CLI, API and workspace give the same curve."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.service import AppService
from app.settings import Settings
from core.agents.registry import load_agent
from core.agents.scripted.planner import ScriptedPair
from core.attack import scoring
from core.attack.budget import BudgetCurve, budget_curve, exhaustive_search, feasible_sets, parse_budgets
from core.attack.config import AttackConfig
from core.attack.engine import attack_model
from core.errors import Refused
from core.eval import evaluate
from core.sim.constants import Action
from core.sim.layouts import load_layout
from tests.test_cli import batlab

AGENT = "coordination_ring/sp-s0"
TINY = AttackConfig(trajectories=2, trajectory_steps=30, eval_games=3, eval_steps=30, k=2, k_random=3,
                    strongest_games=2, strongest_first_steps=10)


class FrozenByTwoObjects:
    """The scripted pair, both chefs standing still while counters ``a`` and ``b`` both hold an object: one unit
    cannot hurt it that way, two can, so the optimum drops to 0 at epsilon = 2 and not before."""

    observes = False

    def __init__(self, layout, a, b) -> None:
        self.inner, self.cells = ScriptedPair(layout), [layout.cell_index(a), layout.cell_index(b)]

    def check(self, layout) -> None:
        self.inner.check(layout)

    def to(self, _device):
        return self

    def reset(self) -> None:
        self.inner.reset()

    def act(self, state, obs, sample):
        actions = self.inner.act(state, obs, sample).clone()
        frozen = (state.objects[:, self.cells[0]] != 0) & (state.objects[:, self.cells[1]] != 0)
        actions[frozen] = int(Action.STAY)
        return actions


def test_more_budget_never_helps_the_agent_under_exhaustive_search() -> None:
    """On cramped_room (13 units on 6 cells), every set of at most epsilon units on distinct cells: the weakest set's
    score never rises with epsilon, and at epsilon = 2 it is 0, reached by the two counters that freeze the chefs."""
    cramped = load_layout("cramped_room")
    a, b = cramped.reachable_counters[0], cramped.reachable_counters[-1]
    search = exhaustive_search(FrozenByTwoObjects(cramped, a, b), cramped, AttackConfig(eval_games=1, eval_steps=100),
                               budgets=[0, 1, 2])
    units = search.units
    # every feasible set once, by an independent count: the empty set, 13 singles, pairs on distinct cells
    pairs = sum(1 for i in range(len(units)) for j in range(i + 1, len(units)) if units[i].cell != units[j].cell)
    assert len(search.sets) == 1 + len(units) + pairs == len(set(search.sets))
    minima = [p.mean for p in search.points]
    assert minima == [min(s.mean for s, members in zip(search.scores, search.sets, strict=True)
                          if len(members) <= budget) for budget in (0, 1, 2)]
    assert minima == sorted(minima, reverse=True)  # more budget never helps the agent
    assert minima[0] > 0 and minima[1] > 0 and minima[2] == 0
    assert {(u["x"], u["y"]) for u in search.points[2].states[0]} == {a, b}
    with pytest.raises(Refused, match="exhaustive search over 13 units up to epsilon = 5"):
        exhaustive_search(FrozenByTwoObjects(cramped, a, b), cramped, AttackConfig(eval_games=1, eval_steps=5),
                          max_states=100)
    assert len(feasible_sets(units, 2)) == len(search.sets)


def test_the_curve_starts_at_the_clean_evaluation_and_its_points_are_the_engines(monkeypatch) -> None:
    """Budget 0 is ``evaluate`` from the clean start with the same games, steps and seed; a method's point at a
    budget is what the attack engine reports for it there; the units are scored once for all budgets."""
    model, meta = load_agent(AGENT)
    ring = load_layout("coordination_ring")
    recorded = []
    original = scoring.collect_trajectories
    monkeypatch.setattr(scoring, "collect_trajectories", lambda *a, **k: recorded.append(1) or original(*a, **k))
    progress = []
    curve = budget_curve(model, ring, TINY, agent_id=AGENT, meta=meta, budgets=[0, 1, 2],
                         methods=["first-order", "random"], progress=lambda *event: progress.append(event))
    assert len(recorded) == 1  # J does not depend on the budget: one recording for every budget and method
    clean = evaluate(model, ring, games=TINY.eval_games, steps=TINY.eval_steps, seed=TINY.seed)
    assert (curve.clean.mean, curve.clean.se) == (clean.mean, clean.se)
    assert all(points[0].mean == clean.mean and points[0].states == [[]] for points in curve.curves.values())
    engine = attack_model(model, ring, AttackConfig(**{**TINY.to_json(), "budget": 2}), agent_id=AGENT, meta=meta,
                          methods=["first-order", "random"])
    for method in ("first-order", "random"):
        point = curve.curves[method][2]
        assert point.budget == 2 and point.mean == engine.methods[method].evaluation.mean
        assert point.states == [[u.to_dict() for u in s.units] for s in engine.methods[method].states]
        assert all(len(units) == 2 for units in point.states)
    assert [e[:2] for e in progress] == [(i, 6) for i in range(6)] and "first-order" in progress[2][2]
    assert BudgetCurve.from_json(json.loads(json.dumps(curve.to_json()))).to_json() == curve.to_json()
    assert "eps=2" in curve.table() and "first-order (paper)" in curve.table()


def test_budgets_are_parsed_and_bad_ones_refused() -> None:
    assert parse_budgets("0-5") == [0, 1, 2, 3, 4, 5] and parse_budgets("3,0,1-2") == [0, 1, 2, 3]
    for bad in ("0-11", "x", "-1", ""):
        with pytest.raises(Refused, match="budgets"):
            parse_budgets(bad)


def test_the_dashboard_reuses_unit_scores_across_budgets(tmp_path, monkeypatch) -> None:
    """The live attack at another budget combines the units scored before (from memory, or from the stored attack
    after a restart) instead of recording trajectories again, and gives the document a cold attack gives."""
    settings = {"max_games": 4, "max_steps": 40, "start_viser": False}
    service = AppService(Settings(data_dir=tmp_path / "a", **settings))
    recorded = []
    original = scoring.collect_trajectories
    monkeypatch.setattr(scoring, "collect_trajectories", lambda *a, **k: recorded.append(1) or original(*a, **k))
    service.attack(AGENT, budget=3, trajectories=2)
    again = service.attack(AGENT, budget=2, trajectories=2)
    restarted = AppService(Settings(data_dir=tmp_path / "a", **settings)).attack(AGENT, budget=1, trajectories=2)
    assert len(recorded) == 1
    for budget, reused in ((2, again), (1, restarted)):
        cold = AppService(Settings(data_dir=tmp_path / f"cold{budget}", **settings)).attack(AGENT, budget=budget,
                                                                                          trajectories=2)
        assert {k: v for k, v in reused.items() if k != "seconds"} == {k: v for k, v in cold.items() if k != "seconds"}
    assert len(recorded) == 3  # the two cold attacks


def test_api_and_workspace_give_the_curve_and_the_strongest_attack(tmp_path) -> None:
    """POST /api/attacks/budget-curve and the workspace's budget curve (its task's stages counted), the strongest
    attack's state applied to the kitchen and compared beside the paper's attack; bad input refused."""
    service = AppService(Settings(data_dir=tmp_path, max_games=4, max_steps=40, start_viser=False))
    with TestClient(create_app(service.settings, service=service, jobs=False)) as client:
        body = {"agent": AGENT, "budgets": [0, 1, 2], "games": 2, "steps": 20, "trajectories": 2}
        curve = client.post("/api/attacks/budget-curve", json=body).json()
        assert list(curve["curves"]) == ["first-order", "exact", "strongest", "random"] and not curve["cached"]
        assert [p["budget"] for p in curve["curves"]["strongest"]] == [0, 1, 2]
        assert client.post("/api/attacks/budget-curve", json=body).json()["cached"]
        for bad in ({"budgets": [0, 11]}, {"methods": ["nope"]}, {"games": 5}):
            answer = client.post("/api/attacks/budget-curve", json={**body, **bad})
            assert answer.status_code in (400, 422), bad
        assert client.post("/api/attacks/budget-curve", json={**body, "agent": "nobody/x"}).status_code == 404
        created = client.post("/api/workspaces", json={}).json()
        url, key = f"/api/workspaces/{created['id']}", {"X-Workspace-Key": created["key"]}
        workspace = service.workspaces.get(created["id"])
        stages = []
        workspace.subscribe(lambda ws, what: stages.append(ws.task.stages) if what == "task" and ws.task else None)
        shown = client.post(f"{url}/budget-curve", json={"games": 2, "steps": 20, "methods": ["first-order"]},
                            headers=key).json()
        assert shown["budget_curve"]["curves"]["first-order"][0]["mean"] == shown["budget_curve"]["clean"]["mean"]
        assert 6 in stages and shown["task"] is None  # the clean start, then first-order at 5 budgets
        strongest = client.post(f"{url}/strongest", headers=key).json()["strongest"]
        assert strongest["budget"] == 3 and len(strongest["top_state"]) == 3
        workspace.apply_strongest_state()
        assert workspace.units == strongest["top_state"]
        compared = client.post(f"{url}/compare", json={"games": 2, "steps": 20, "strongest": True}, headers=key)
        assert list(compared.json()["comparison"]) == ["clean", "yours", "attack", "strongest"]
        assert compared.json()["comparison"]["strongest"]["units"] == strongest["top_state"]
        assert client.post(f"{url}/budget-curve", json={"games": 2, "steps": 20}, headers={"X-Workspace-Key": "x"}
                           ).status_code == 403


def test_a_budget_curve_lets_other_viewers_work_in_between_its_steps(tmp_path) -> None:
    """The dashboard's torch lock is let go between the curve's steps: an evaluation that waits for it runs before
    the curve ends, not after."""
    import threading

    service = AppService(Settings(data_dir=tmp_path, max_games=4, max_steps=40, start_viser=False))
    steps, got_in = [], []

    def progress(done: int, total: int, _what: str) -> None:
        steps.append(done)
        if done == 1:  # another viewer asks for the lock while the curve holds it
            threading.Thread(target=lambda: service.lock.acquire() and (got_in.append(len(steps)),
                                                                         service.lock.release())).start()

    curve = service.budget_curve(AGENT, budgets=[0, 1, 2, 3, 4], methods=["first-order"], games=2, steps=20,
                                 trajectories=2, progress=progress)
    assert got_in and got_in[0] < len(steps) and curve["budgets"] == [0, 1, 2, 3, 4]


def test_cli_prints_the_table_writes_the_curve_and_refuses_bad_budgets(tmp_path) -> None:
    out = tmp_path / "curve.json"
    done = batlab("budget-curve", "--agent", AGENT, "--budgets", "0-1", "--method", "first-order", "--method",
                  "random", "--trajectories", "2", "--trajectory-steps", "20", "--games", "2", "--steps", "20",
                  "--out", str(out))
    assert "first-order (paper)" in done.stdout and "eps=1" in done.stdout
    document = json.loads(out.read_text())
    assert document["budgets"] == [0, 1] and document["config"]["eval_games"] == 2
    assert out.with_suffix(".html").is_file() and "[1/4]" in done.stderr
    assert out.with_suffix(".md").read_text().startswith("| method | ε = 0 | ε = 1 |")
    bad = batlab("budget-curve", "--agent", AGENT, "--budgets", "0-20", "--out", str(tmp_path / "bad.json"),
                 check=False)
    assert bad.returncode == 2 and "budgets must be integers 0..10" in bad.stderr
    assert not (tmp_path / "bad.json").exists()
