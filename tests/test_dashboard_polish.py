"""What a newcomer meets first, through FastAPI's TestClient: the API docs need nothing from outside the server, and a
JSON body with NaN/Infinity is refused with a message about the input and where it is."""

from __future__ import annotations

import json
import re
from pathlib import Path

import plotly.colors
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


# ---------------------------------------------------------------------- charts an outsider can read


def _committed_attack():
    from core.attack.document import AttackResult

    result = AttackResult.read(Path("docs/results/attacks/cross__sp-s0/attack.json"))
    return result, load_layout(result.layout)


def test_heatmap_says_what_its_colours_mean_in_plain_words() -> None:
    from core.attack.report import heatmap_figure

    result, layout = _committed_attack()
    figure = heatmap_figure(layout, result)
    scaled = [trace for trace in figure.data if trace.showscale]
    title = scaled[0].colorbar.title.text.replace("<br>", " ")
    assert len(scaled) == 1 and title.startswith("J, first-order attack score") and "red = stronger attack" in title
    for trace in figure.data:  # one symmetric RdBu_r scale: white is J = 0 in every panel
        assert trace.zmin == -trace.zmax and [c for _, c in trace.colorscale] == list(plotly.colors.sequential.RdBu_r)
    hover = "\n".join(cell for trace in figure.data for row in trace.customdata for cell in row)
    assert "seen" not in hover and "counter (" in hover and "pot (" in hover
    kept = next(u for u in result.units if u.unit.kind == "onion" and not u.filtered)
    assert f"already there in {100 * kept.frequency:.1f}% of the agent's own game steps" in hover
    filtered = [u for u in result.units if u.filtered]
    assert filtered and hover.count("filtered out") == len(filtered)


def test_the_scene_overlay_uses_the_heatmaps_colours() -> None:
    from app.scene.style import heat_colour

    def plotly_colour(t: float) -> tuple[int, ...]:
        text = plotly.colors.sample_colorscale("RdBu_r", [t])[0]
        return tuple(float(v) for v in text.removeprefix("rgb(").removesuffix(")").split(","))

    for value in (-3.0, -1.0, -0.37, 0.0, 0.05, 0.5, 0.93, 1.0, 2.0):
        expected = plotly_colour((max(-1.0, min(1.0, value)) + 1) / 2)
        assert all(abs(a - b) <= 1 for a, b in zip(heat_colour(value, 1.0), expected, strict=True)), value
    assert heat_colour(5.0, 0.0) == heat_colour(0.0, 1.0)  # no scale yet: J = 0's white


def test_scene_charts_title_every_axis_and_keep_the_legend_off_the_plot() -> None:
    from app.scene.panels import job_curves, show_comparison

    kick = [{"stage": "kickstart", "epoch": e, "val_loss": 1 / (e + 1)} for e in range(4)]
    fine = [{"stage": "finetune", "global_step": 1000 * i, "charts/episode_score": i} for i in range(4)]
    for metrics in (kick, fine, kick + fine):
        figure = job_curves(metrics)
        layout = figure.layout
        for trace in figure.data:
            for axis in (layout[f"xaxis{(trace.xaxis or 'x')[1:]}"], layout[f"yaxis{(trace.yaxis or 'y')[1:]}"]):
                assert axis.title.text and axis.automargin, (trace.name, axis)
        assert layout.legend.orientation == "h" and layout.legend.yref == "container" and layout.legend.y == 0
    panel = type("Panel", (), {"bars": type("Handle", (), {"visible": False, "figure": None})()})()
    entry = {"mean": 10.0, "se": 1.0, "units": [], "games": 32, "steps": 400, "partner": "cross/sp-s1"}
    show_comparison(panel, {"clean": entry, "yours": entry, "attack": entry})
    layout = panel.bars.figure.layout
    assert len(layout.title.text) <= 30  # fits the GUI panel's width (the long one was cut off)
    assert "32 games x 400 steps" in layout.xaxis.title.text and "cross/sp-s1" in layout.xaxis.title.text
    assert layout.yaxis.title.text and layout.xaxis.automargin and layout.yaxis.automargin
