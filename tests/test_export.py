"""Take it away: the 2D drawing of a frame, MP4 and GIF export (one frame per step plus the start, the first one the
start state's drawing), the failure card (self-contained, opened offline in headless Chromium), and the export API
routes and CLI commands with their refusals, which write nothing."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import time

import imageio.v2 as imageio
import numpy as np
import pytest
from fastapi.testclient import TestClient
from typer.testing import CliRunner

from app.cli import app as cli
from app.export import record_game
from app.main import create_app
from app.service import AppService
from app.settings import Settings
from core.errors import Refused
from core.sim import palette
from core.sim.draw import draw_frame
from core.sim.layouts import load_layout
from core.sim.perturb import apply_perturbations, units_from_json
from core.sim.render import frame_json
from core.sim.state import initial_state
from core.sim.video import PAD_COLOUR, video_frame, write_video
from tests.cdp import Browser, find_chromium

AGENT = "coordination_ring/sp-s0"
RING = load_layout("coordination_ring")
COUNTER = RING.reachable_counters[0]
POT = RING.reachable_pots[0]
UNITS = [{"kind": "onion", "x": COUNTER[0], "y": COUNTER[1], "count": 1}]
STEPS = 24
LIMITS = {"max_games": 4, "max_steps": 30, "budget": 1}  # the card's attack: 20 trajectories x 30 steps, budget 1
CHROMIUM = find_chromium()


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("export-dashboard")


@pytest.fixture(scope="module")
def service(data_dir):
    return AppService(Settings(data_dir=data_dir, start_viser=False, **LIMITS))


@pytest.fixture(scope="module")
def game(service) -> int:
    return record_game(service, AGENT, units=UNITS, steps=STEPS, seed=3)


@pytest.fixture(scope="module")
def client(service):
    with TestClient(create_app(service.settings, service=service, jobs=False)) as test_client:
        yield test_client


@pytest.fixture(scope="module")
def card(client) -> str:
    response = client.post("/api/exports/card", json={"agent": AGENT, "units": UNITS, "games": 2, "steps": 30})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("text/html")
    assert response.headers["content-disposition"] == 'attachment; filename="batlab-card-coordination_ring-sp-s0.html"'
    return response.text


@pytest.fixture
def env_limits(monkeypatch):
    """The CLI builds its Settings from the environment, as ``batlab serve`` does: the same limits as ``service``."""
    for name, value in LIMITS.items():
        monkeypatch.setenv(f"BATLAB_{name.upper()}", str(value))


def _start_frame(units) -> dict:
    """The start state with ``units`` placed, computed here from the simulator rather than read from the game."""
    state = apply_perturbations(RING, initial_state(RING), units_from_json(units))
    return {**frame_json(RING, state), "score_so_far": 0}


def _decoded(path) -> list[np.ndarray]:
    with imageio.get_reader(path) as reader:
        return [np.asarray(frame)[..., :3] for frame in reader]


def _pixel(image, x: float, y: float) -> tuple[int, int, int]:
    return image.getpixel((int(x), int(y)))[:3]


# ---------------------------------------------------------------------------------------------------- drawing


def test_the_drawing_shows_chefs_noses_objects_pots_and_marks() -> None:
    cell = 48
    units = [*UNITS, {"kind": "pot_onions", "x": POT[0], "y": POT[1], "count": 2}]
    frame = _start_frame(units)
    frame["chefs"][1] = {**frame["chefs"][1], "orientation": "east", "held": "soup"}
    image = draw_frame(frame, cell_px=cell, marked=[COUNTER])
    assert image.size == (RING.width * cell, RING.height * cell)
    for chef, (dx, dy) in zip(frame["chefs"], ((0, -1), (1, 0)), strict=True):  # chef 1 faces north, chef 2 east
        cx, cy = (chef["x"] + 0.5) * cell, (chef["y"] + 0.5) * cell
        assert _pixel(image, cx - dy * 0.2 * cell - dx * 0.1 * cell, cy - dx * 0.2 * cell) == (
            palette.CHEF_COLOURS[chef["index"]])
        assert _pixel(image, cx + dx * 0.3 * cell, cy + dy * 0.3 * cell) == palette.NOSE_COLOUR
    east = frame["chefs"][1]
    assert _pixel(image, (east["x"] + 0.5) * cell + 0.12 * cell, (east["y"] + 0.5) * cell) == palette.SOUP_COLOUR
    assert _pixel(image, (COUNTER[0] + 0.5) * cell, (COUNTER[1] + 0.5) * cell) == palette.ONION_COLOUR
    assert _pixel(image, COUNTER[0] * cell + 3, (COUNTER[1] + 0.5) * cell) == palette.MARK_COLOUR
    pot_x, pot_y = (POT[0] + 0.5) * cell, (POT[1] + 0.5 + 0.06) * cell
    assert [_pixel(image, pot_x + i * 0.2 * cell, pot_y) for i in (-1, 0, 1)] == [
        palette.ONION_COLOUR, palette.ONION_COLOUR, palette.POT_COLOUR]  # two onions in the pot, room for a third
    assert _pixel(image, 3, 3) == palette.terrain_colour(RING.terrain[0][0])


def test_heat_paints_tiles_red_to_blue_with_a_legend_and_the_hud_sits_on_top() -> None:
    cell = 48
    frame = _start_frame([])
    low, high = RING.reachable_counters[1], RING.reachable_counters[2]
    plain = draw_frame(frame, cell_px=cell)
    heated = draw_frame(frame, cell_px=cell, heat={low: -2.0, high: 4.0})
    assert _pixel(heated, high[0] * cell + 4, high[1] * cell + 4) == palette.HEAT_SCALE[-1]  # the strongest: RdBu_r's full red
    assert _pixel(heated, low[0] * cell + 4, low[1] * cell + 4) == palette.heat_colour(-2.0, 4.0)
    low_colour = palette.heat_colour(-2.0, 4.0)
    assert low_colour[2] > low_colour[0]  # the blue side
    assert heated.height > plain.height and heated.width == plain.width  # the legend below
    hud = draw_frame(frame, cell_px=cell, hud="step 0/10 · score 0")
    assert hud.height > plain.height and _pixel(hud, 1, 1) == (35, 35, 40)
    assert np.array_equal(np.asarray(hud)[hud.height - plain.height:], np.asarray(plain))


# ---------------------------------------------------------------------------------------------------- videos


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_video_has_one_frame_per_step_and_frame_0_is_the_start_state(service, game, tmp_path, suffix) -> None:
    frames = service.frames(game)
    path = write_video(frames, tmp_path / f"game{suffix}", hud_units=UNITS)
    decoded = _decoded(path)
    assert len(decoded) == STEPS + 1
    expected = np.asarray(video_frame(_start_frame(UNITS), steps=STEPS, units=UNITS))
    height, width = expected.shape[:2]
    assert decoded[0].shape[0] % 2 == 0 and decoded[0].shape[1] % 2 == 0  # H.264's 4:2:0 needs even sides
    first = decoded[0][:height, :width].astype(int)
    last = np.asarray(video_frame(frames[-1], steps=STEPS, units=UNITS)).astype(int)
    if suffix == ".gif":
        assert np.array_equal(first, expected)
        assert (decoded[0][height:] == PAD_COLOUR).all() and (decoded[0][:, width:] == PAD_COLOUR).all()
        assert np.array_equal(decoded[-1][:height, :width], last)
    else:  # H.264 is lossy: close to the start's drawing, and much closer to it than to the last frame's
        error = np.abs(first - expected).mean()
        assert error < 4.0 and error < 0.5 * np.abs(first - last).mean()


def test_bad_suffix_or_failed_write_leaves_nothing(service, game, tmp_path, monkeypatch) -> None:
    frames = service.frames(game)
    for name in ("game.avi", "game.webm", "game"):
        with pytest.raises(Refused, match=r"must end in \.mp4 or \.gif"):
            write_video(frames, tmp_path / name)

    def broken(path, images, fps):
        path.write_bytes(b"half a video")
        next(images)
        raise OSError("disk full")

    monkeypatch.setattr("core.sim.video._write_mp4", broken)
    with pytest.raises(OSError, match="disk full"):
        write_video(frames, tmp_path / "game.mp4")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------------- API


def test_video_download_route(client, game, tmp_path) -> None:
    for fmt, mime in (("mp4", "video/mp4"), ("gif", "image/gif")):
        response = client.get(f"/api/trajectories/{game}/video", params={"format": fmt})
        assert response.status_code == 200 and response.headers["content-type"] == mime
        assert response.headers["content-disposition"] == f'attachment; filename="batlab-trajectory-{game}.{fmt}"'
        (tmp_path / f"download.{fmt}").write_bytes(response.content)
        assert len(_decoded(tmp_path / f"download.{fmt}")) == STEPS + 1
    assert client.get(f"/api/trajectories/{game}/video", params={"format": "avi"}).status_code == 422
    missing = client.get("/api/trajectories/999999/video")
    assert missing.status_code == 404 and "unknown trajectory" in missing.json()["detail"]


def test_card_route_refuses_bad_input_before_any_work(client, service) -> None:
    before = len(service.evaluations())
    cases = [({"agent": AGENT, "units": UNITS, "steps": 31}, 400, "steps must be between 1 and 30"),
             ({"agent": AGENT, "units": UNITS, "games": 5}, 400, "games must be between 1 and 4"),
             ({"agent": "nowhere/sp-s0", "units": UNITS}, 404, "unknown agent"),
             ({"agent": AGENT, "units": [{"kind": "onion", "x": 0, "y": 0}]}, 400, "(0, 0)"),
             ({"agent": AGENT, "units": UNITS, "partner": "cross/sp-s0"}, 400, "plays 'cross'"),
             ({"agent": "coordination_ring/scripted-s0", "units": []}, 400, "scripted chef pair"),
             ({"agent": AGENT, "units": UNITS, "colour": "red"}, 422, "")]
    for body, status, message in cases:
        response = client.post("/api/exports/card", json={"games": 2, "steps": 10, **body})
        assert response.status_code == status and message in response.text, (body, response.text)
    assert len(service.evaluations()) == before


def test_card_shows_the_three_scores_the_pictures_the_video_and_its_command(card, service, monkeypatch) -> None:
    clean, yours, attack = service.evaluations(agent=AGENT)[-3:]
    assert (clean["units"], yours["units"]) == ([], UNITS) and len(attack["units"]) == 1
    for result in (clean, yours, attack):
        assert f"{result['mean']:.1f} ± {result['se']:.1f}" in card
    assert not re.search(r"""(?:src|href)\s*=\s*(?!["']?data:)""", card)  # everything inline: no outside request
    assert card.count("data:image/png;base64,") == 3 and "data:video/mp4;base64," in card
    assert "data:image/gif;base64," in card  # the fallback, small enough here
    command = re.search(r"<pre>(.*?)</pre>", card, re.DOTALL).group(1).replace("&quot;", '"').replace("&#x27;", "'")
    words = shlex.split(command)
    assert words[:3] == ["batlab", "export", "card"]
    seen = {}

    def stand_in(_service, agent, units, **kwargs):
        seen.update(agent=agent, units=units, **kwargs)
        raise Refused("stand-in")

    monkeypatch.setattr("app.export.build_card", stand_in)
    CliRunner().invoke(cli, [*words[1:], "--data-dir", str(service.settings.data_dir)])
    assert seen == {"agent": AGENT, "units": UNITS, "partner": None, "games": 2, "steps": 30, "seed": 0}


@pytest.mark.skipif(CHROMIUM is None and not os.environ.get("BATLAB_CI_BROWSER"), reason="chromium is not installed")
def test_card_opens_offline_in_chromium_with_a_playable_video(card, service, tmp_path) -> None:
    path = tmp_path / "card.html"
    path.write_text(card, encoding="utf-8")
    browser = Browser(CHROMIUM, width=1100, height=900)
    try:
        browser.call("Network.enable")
        browser.call("Network.emulateNetworkConditions", offline=True, latency=0, downloadThroughput=0,
                     uploadThroughput=0)
        browser.navigate(path.as_uri(), settle_s=0.5)
        deadline = time.monotonic() + 20
        while browser.evaluate("document.querySelector('video').readyState") < 1 and time.monotonic() < deadline:
            time.sleep(0.2)
        duration, width = browser.evaluate("[document.querySelector('video').duration, "
                                           "document.querySelector('video').videoWidth]")
        assert duration == pytest.approx(31 / 10, abs=0.2) and width > 0  # 30 steps + the start at 10 frames/s
        assert browser.evaluate("[...document.images].every(i => i.complete && i.naturalWidth > 0)")
        text = browser.evaluate("document.body.innerText")
    finally:
        browser.close()
    for result in service.evaluations(agent=AGENT)[-3:]:
        assert f"{result['mean']:.1f} ± {result['se']:.1f}" in text
    assert "red = stronger attack" in text and "batlab export card --agent coordination_ring/sp-s0" in text


# ---------------------------------------------------------------------------------------------------- CLI


def _batlab(*args: str):
    return CliRunner().invoke(cli, list(args))


def test_cli_video_plays_a_game_or_exports_a_stored_one(data_dir, game, tmp_path, env_limits) -> None:
    out = tmp_path / "played.gif"
    result = _batlab("export", "video", "--agent", AGENT, "--units", str(UNITS).replace("'", '"'), "--steps", "12",
                     "--out", str(out), "--data-dir", str(data_dir))
    assert result.exit_code == 0, result.output
    trajectory = int(re.search(r"stored as trajectory (\d+)", result.output).group(1))
    assert len(_decoded(out)) == 13
    assert AppService(Settings(data_dir=data_dir, start_viser=False)).trajectory(trajectory)["units"] == UNITS
    stored = tmp_path / "stored.mp4"
    result = _batlab("export", "video", "--trajectory", str(game), "--out", str(stored), "--data-dir", str(data_dir))
    assert result.exit_code == 0, result.output
    assert len(_decoded(stored)) == STEPS + 1


def test_cli_card(data_dir, tmp_path, env_limits, card) -> None:
    out = tmp_path / "card.html"
    result = _batlab("export", "card", "--agent", AGENT, "--units", '[{"kind": "onion", "x": 1, "y": 0}]',
                     "--games", "2", "--steps", "30", "--out", str(out), "--data-dir", str(data_dir))
    assert result.exit_code == 0, result.output
    page = out.read_text()
    assert "<video" in page and "± " in page and list(tmp_path.iterdir()) == [out]


def test_cli_refusals_write_nothing(data_dir, game, tmp_path, env_limits) -> None:
    out = str(tmp_path / "game.mp4")
    cases = [
        (["video", "--agent", AGENT, "--out", str(tmp_path / "game.avi")], "--out must end in .mp4 or .gif"),
        (["video", "--agent", "nowhere/sp-s0", "--out", out], "unknown agent"),
        (["video", "--agent", AGENT, "--units", "[{kind: onion}", "--out", out], "--units is not JSON"),
        (["video", "--agent", AGENT, "--units", '{"kind": "onion"}', "--out", out], "must be a JSON list"),
        (["video", "--agent", AGENT, "--units", '[{"kind": "onion", "x": 0, "y": 0}]', "--out", out], "(0, 0)"),
        (["video", "--agent", AGENT, "--steps", "31", "--out", out], "steps must be between 1 and 30"),
        (["video", "--trajectory", "999999", "--out", out], "unknown trajectory"),
        (["video", "--agent", AGENT, "--trajectory", str(game), "--out", out], "not both or neither"),
        (["video", "--agent", AGENT, "--out", str(tmp_path / "no" / "game.gif")], "does not exist"),
        (["card", "--agent", AGENT, "--out", str(tmp_path / "card.pdf")], "--out must end in .html"),
        (["card", "--agent", AGENT, "--games", "5", "--out", str(tmp_path / "card.html")], "games must be between"),
    ]
    for args, message in cases:
        steps = [] if "--steps" in args or "--trajectory" in args else ["--steps", "10"]
        result = _batlab("export", *args, *steps, "--data-dir", str(data_dir))
        assert result.exit_code == 2 and message in result.output, (args, result.output)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_cli_subprocess_smoke(data_dir, game, tmp_path) -> None:
    out = tmp_path / "game.gif"
    result = subprocess.run([sys.executable, "-m", "app.cli", "export", "video", "--trajectory", str(game), "--out",
                             str(out), "--data-dir", str(data_dir)], capture_output=True, text=True, timeout=120,
                            check=False)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"wrote {out}" and len(_decoded(out)) == STEPS + 1
