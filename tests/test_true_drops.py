"""The true-drop heatmap: paired games with common random numbers, the true drop of an agent whose drops are known
by construction, the service's cache, the API and the CLI, and the workspace's heatmap value selector."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from fastapi.testclient import TestClient

from app.main import create_app
from app.placement import HEAT_VALUES, heat_values
from app.scene import start_scene
from app.service import AppService
from app.settings import Settings
from app.workspaces import Durations, Workspace
from core.agents.checkpoint import CHECKPOINT_ROOT
from core.agents.policy import CommonRandomSampler, Sampler
from core.agents.registry import load_agent
from core.agents.scripted import ScriptedPair
from core.attack.ground_truth import unit_drops
from core.errors import Refused
from core.eval import evaluate, paired_differences
from core.sim.constants import DIRECTION_DELTAS, Action
from core.sim.layout import Layout
from core.sim.layouts import load_layout
from core.sim.perturb import enumerate_unit_perturbations
from core.sim.state import State, initial_state
from tests.test_dashboard_scene import free_port

AGENT = "coordination_ring/sp-s0"
RING = load_layout("coordination_ring")


# ---------------------------------------------------------------------- common random numbers


def test_the_paired_sampler_draws_each_rows_softmax_from_its_games_uniforms() -> None:
    probabilities = torch.tensor([0.5, 0.2, 0.1, 0.1, 0.1, 0.0])
    sampler = CommonRandomSampler(games=20_000, steps=1, greedy=False, seed=3)
    sampler.start(torch.arange(20_000))
    actions = sampler(probabilities.log().expand(40_000, 6))
    frequencies = torch.bincount(actions, minlength=6).double() / actions.numel()
    assert torch.allclose(frequencies, probabilities.double(), atol=0.01) and frequencies[5] == 0
    with pytest.raises(Refused, match="drawn for 1 steps"):
        sampler(probabilities.log().expand(40_000, 6))  # a second step: its numbers were never drawn


def test_paired_games_of_two_starts_share_their_draws_whatever_the_batching() -> None:
    """Game g of every start draws the same numbers, so from two copies of one start the games are identical and
    the paired drop is exactly 0; unpaired, each game has its own draws. The pairing holds across chunks."""
    model, _ = load_agent(AGENT)
    start = initial_state(RING)
    options = {"games": 3, "steps": 60, "start_states": [start, start], "seed": 5}
    paired = evaluate(model, RING, paired=True, **options)
    assert paired.scores[:3] == paired.scores[3:] and paired_differences(paired)[1] == {"mean": 0.0, "se": 0.0}
    assert evaluate(model, RING, paired=True, max_batch=2, **options).scores == paired.scores
    unpaired = evaluate(model, RING, **options)
    assert unpaired.scores == evaluate(model, RING, **options).scores  # both protocols are deterministic per seed


# ---------------------------------------------------------------------- a drop known by construction


class ReplayUnlessOccupied:
    """A hand-built agent: it replays a recorded game's joint actions step by step, and both chefs stay whenever
    anything lies on the ``key`` counter. Its drop for an object on the key counter is its whole score; for an
    object on a counter its game never touches it is exactly 0 (the same actions play the same game)."""

    observes = False

    def __init__(self, actions: list[tuple[int, int]], key: int) -> None:
        self.actions, self.key = torch.tensor(actions), key

    def check(self, layout: Layout) -> None:
        """Plays the layout it was recorded on."""

    def to(self, device: torch.device | str) -> ReplayUnlessOccupied:
        return self

    def reset(self) -> None:
        """Nothing to forget: the actions are indexed by the game's timestep."""

    def act(self, state: State, obs: torch.Tensor | None, sample: Sampler) -> torch.Tensor:
        actions = self.actions[state.timestep].clone()
        actions[state.objects[:, self.key] != 0] = int(Action.STAY)
        return actions


def _touched(layout: Layout, states: list[State], actions: list[tuple[int, int]]) -> set[tuple[int, int]]:
    """The cells a chef interacts with in a recorded game (facing them, pressing interact)."""
    cells = set()
    for state, joint in zip(states, actions, strict=False):
        for chef, action in enumerate(joint):
            if action == Action.INTERACT:
                x, y = layout.cell_at(int(state.pos[0, chef]))
                dx, dy = DIRECTION_DELTAS[int(state.ori[0, chef])]
                cells.add((x + dx, y + dy))
    return cells


def test_the_true_drop_of_an_agent_that_stops_when_one_counter_is_taken() -> None:
    recorded = evaluate(ScriptedPair(RING), RING, games=1, steps=120, record=True).recorded
    assert recorded is not None and sum(recorded.rewards) > 0
    touched = _touched(RING, recorded.states, recorded.actions)
    untouched = [c for c in RING.reachable_counters if c not in touched]
    key = untouched[0]
    agent = ReplayUnlessOccupied(recorded.actions, RING.cell_index(key))
    units = enumerate_unit_perturbations(RING)
    measured = unit_drops(agent, RING, units, games=2, steps=120)
    whole = float(sum(recorded.rewards))
    assert measured.clean.mean == whole and measured.paired and measured.games == 2
    for unit, drop, se in zip(units, measured.drops, measured.drop_se, strict=True):
        if unit.cell == key:
            assert (drop, se) == (whole, 0.0), unit  # the agent never moves: its whole score is lost
        elif unit.kind != "pot_onions" and unit.cell in untouched:
            assert (drop, se) == (0.0, 0.0), unit  # never touched: the same game
    assert max(measured.drops) == whole and len(untouched) >= 2  # another untouched counter was checked at 0


# ---------------------------------------------------------------------- the service, its cache, the API


@pytest.fixture
def service(tmp_path):
    """A dashboard service on a copy of one shipped agent (so its sidecar can be touched), small game bounds."""
    agents = tmp_path / "agents" / "coordination_ring"
    agents.mkdir(parents=True)
    for suffix in (".json", ".safetensors"):
        shutil.copy(CHECKPOINT_ROOT / "coordination_ring" / f"sp-s0{suffix}", agents)
    return AppService(Settings(data_dir=tmp_path / "data", checkpoint_root=tmp_path / "agents", max_games=4,
                               max_steps=100, start_viser=False))


def test_true_drops_are_cached_per_agent_file_start_and_protocol(service, tmp_path) -> None:
    fractions: list[float] = []
    first = service.true_drops(AGENT, games=2, progress=fractions.append)
    assert not first["cached"] and first["steps"] == 100 and first["paired"]  # 800 steps capped at max_steps
    assert len(first["units"]) == len(enumerate_unit_perturbations(RING)) and fractions[-1] == pytest.approx(1.0)
    assert fractions == sorted(fractions) and len(fractions) == 100
    again = service.true_drops(AGENT, games=2)
    assert again["cached"] and again["units"] == first["units"]
    assert not service.true_drops(AGENT, games=2, seed=1)["cached"]
    placed = [{"kind": "onion", "x": RING.reachable_counters[0][0], "y": RING.reachable_counters[0][1], "count": 1}]
    from_placed = service.true_drops(AGENT, games=2, units=placed)
    assert not from_placed["cached"] and from_placed["start_units"] == placed
    assert len(from_placed["units"]) < len(first["units"])  # the taken counter offers no units
    sidecar = tmp_path / "agents" / "coordination_ring" / "sp-s0.json"
    os.utime(sidecar, ns=(sidecar.stat().st_atime_ns, sidecar.stat().st_mtime_ns + 10**9))
    assert not service.true_drops(AGENT, games=2)["cached"]  # a changed agent file is measured again
    with pytest.raises(Refused, match="games must be between 1 and 4"):
        service.true_drops(AGENT, games=5)
    with pytest.raises(Refused, match="scripted chef pair"):
        service.true_drops("coordination_ring/scripted-s0")


def test_the_api_measures_true_drops_and_j_exact(service) -> None:
    with TestClient(create_app(service.settings, service=service, jobs=False)) as client:
        answer = client.post("/api/attacks/true-drops", json={"agent": AGENT, "games": 2})
        assert answer.status_code == 200, answer.text
        body = answer.json()
        assert body["games"] == 2 and {"true_drop", "true_drop_se", "kind"} <= set(body["units"][0])
        assert client.post("/api/attacks/true-drops", json={"agent": AGENT, "games": 2}).json()["cached"]
        assert client.post("/api/attacks/true-drops", json={"agent": AGENT, "games": 9}).status_code == 400
        assert client.post("/api/attacks/true-drops", json={"agent": "cross/nothing-s0"}).status_code == 404
        exact = client.post("/api/attacks", json={"agent": AGENT, "exact": True, "trajectories": 2}).json()
        assert all(isinstance(u["j_exact"], float) for u in exact["units"])
        plain = client.post("/api/attacks", json={"agent": AGENT, "trajectories": 2}).json()
        assert not plain["cached"]  # another cache entry, which reuses the units scored (J_exact included)
        assert [u["j"] for u in plain["units"]] == [u["j"] for u in exact["units"]]


# ---------------------------------------------------------------------- the workspace's heatmap value


def test_the_heatmap_value_selector_computes_what_it_needs_as_a_task(service) -> None:
    workspace = Workspace(service, Durations(), "coordination_ring")
    tasks: list[dict] = []
    workspace.subscribe(lambda ws, what: tasks.append(ws.task.public()) if what == "task" and ws.task else None,
                        viewer=False)
    with pytest.raises(Refused, match="unknown heatmap value"):
        workspace.set_heat_value("Q")
    workspace.set_heat_value("true drop")
    assert workspace.heat_value == "true drop" and workspace.heat_kind == "onion" and workspace.task is None
    assert [t["stages"] for t in tasks][-1] == 2 and tasks[0]["what"].startswith("scoring every unit")
    fractions = [t["fraction"] for t in tasks if t["stage"] == 2 and t["fraction"] is not None]
    assert fractions and fractions[-1] == pytest.approx(1.0)  # the bar follows the games played
    shown = workspace.heat_attack()
    assert shown is not None and all("true_drop" in u for u in shown["units"])
    agreement = workspace.public()["agreement"]
    assert agreement["J vs true drop"] is not None and agreement["J_exact vs true drop"] is None
    tasks.clear()
    workspace.set_heat_value("J")  # everything known: nothing computed
    assert tasks == [] and workspace.heat_value == "J"
    workspace.set_heat_value("J_exact")
    assert all(isinstance(u["j_exact"], float) for u in workspace.attack["units"])
    assert None not in workspace.public()["agreement"].values() and workspace.true_drops is not None
    assert set(HEAT_VALUES) == {"J", "J_exact", "true drop"}


def test_the_scene_colours_by_the_chosen_value_and_shows_the_spearman(service) -> None:
    server, scene = start_scene(service, host="127.0.0.1", port=free_port())
    try:
        workspace = scene.workspaces.create("coordination_ring")
        view = scene.view(scene.server, workspace)
        workspace.set_heat_value("true drop")
        assert view.gui.attack.value.value == "true drop" and view.gui.attack.heatmap.visible
        assert "Spearman over the 20 units" in view.gui.attack.agreement.content
        assert "J vs true drop **" in view.gui.attack.agreement.content
        values = heat_values(workspace.heat_attack(), "onion", "true drop")
        bound = max(abs(v) for v in values.values())
        from core.sim.palette import heat_colour

        for cell, value in values.items():
            assert tuple(view.kitchen.tiles[cell].color) == heat_colour(value, bound)
        figure = view.gui.attack.heatmap.figure
        assert "true drop" in figure.data[0].colorbar.title.text
        assert any("(score lost)" in str(text) for row in figure.data[0].customdata for text in row)
    finally:
        scene.close()
        server.stop()


def test_the_cli_prints_the_true_drop_table_as_json() -> None:
    result = subprocess.run(
        [sys.executable, "-c", "from app.cli import app; app()", "true-drops", "--agent", AGENT, "--games", "2",
         "--steps", "30", "--trajectories", "2", "--trajectory-steps", "30", "--json", "--threads", "1"],
        check=False, capture_output=True, text=True, timeout=120,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert result.returncode == 0, result.stderr
    table = json.loads(result.stdout)
    assert table["games"] == 2 and table["steps"] == 30 and len(table["units"]) == 20
    assert set(table["spearman"]) == {"J vs J_exact", "J vs true drop", "J_exact vs true drop"}
    assert table["spearman"]["J_exact vs true drop"] is None  # --no-exact: J_exact was not computed


# ---------------------------------------------------------------------- in a browser


@pytest.mark.slow
def test_the_true_drop_heatmap_in_a_browser(tmp_path) -> None:
    """The scene at 1280 x 800 with the heatmap coloured by the true drop, a cell's three values on hover and the
    Spearman beside it (BATLAB_TRUE_DROP_SCREENSHOT: where the screenshot goes; docs/dashboard-true-drop.png)."""
    import urllib.parse
    import urllib.request

    from tests.cdp import Browser, find_chromium, png_colours, serving

    chromium = find_chromium()
    if chromium is None:
        pytest.skip("chromium is not installed")

    def post(url: str, body: dict, headers: dict) -> dict:
        request = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                         headers={"Content-Type": "application/json", **headers})
        return json.loads(urllib.request.urlopen(request, timeout=900).read())

    shot = os.environ.get("BATLAB_TRUE_DROP_SCREENSHOT")
    short = {} if shot else {"BATLAB_MAX_STEPS": "200"}  # CI checks the wiring on 200-step games; the picture is 800
    with serving(tmp_path, env={"OMP_NUM_THREADS": "1", **short}) as (base, viser_url):
        created = post(f"{base}/api/workspaces", {}, {})
        key = {"X-Workspace-Key": created["key"]}
        post(f"{base}/api/workspaces/{created['id']}/heat-value", {"value": "J_exact"}, key)
        shown = post(f"{base}/api/workspaces/{created['id']}/heat-value", {"value": "true drop"}, key)
        assert shown["heat_value"] == "true drop" and None not in shown["agreement"].values()
        socket = viser_url.replace("http", "ws", 1) + f"/w/{created['id']}/{created['key']}"
        browser = Browser(chromium, width=1280, height=800)
        try:
            browser.set_viewport(1280, 800)
            browser.navigate(f"{viser_url}/?websocket={urllib.parse.quote(socket, safe='')}", settle_s=6)
            assert browser.wait_for("document.body.innerText.includes('Spearman over the 20 units')", timeout_s=60)
            plot = """[...document.querySelectorAll('.js-plotly-plot')].filter(p => p.getBoundingClientRect().height > 0
                && p.textContent.includes('true drop'))[0]"""
            browser.evaluate(f"{plot}.scrollIntoView({{block: 'center'}})")
            time.sleep(1)
            # the counter (1, 0), placed through the plot's own axes (whichever way its y axis runs)
            box = browser.evaluate(f"""(() => {{ const p = {plot}, r = p.getBoundingClientRect();
                const xa = p._fullLayout.xaxis, ya = p._fullLayout.yaxis;
                return [r.left + xa._offset + xa.l2p(1), r.top + ya._offset + ya.l2p(0)]; }})()""")
            x, y = box
            browser.evaluate("""[...document.querySelectorAll('button')].filter(b => b.closest('.mantine-Notification-root'))
                .forEach(b => b.click())""")  # the software-WebGL notice of a headless browser
            time.sleep(0.5)
            browser.call("Input.dispatchMouseEvent", type="mouseMoved", x=x, y=y)
            time.sleep(1)
            hover = browser.evaluate("[...document.querySelectorAll('.hoverlayer')].map(e => e.textContent).join(' ')")
            screenshot = browser.screenshot()
            if shot:
                Path(shot).write_bytes(screenshot)
            assert png_colours(screenshot) > 100
            assert "J_exact" in hover and "true drop" in hover, (hover, box)
        finally:
            browser.close()
