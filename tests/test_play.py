"""Play it yourself: the engine against the simulator, and the WebSocket a browser plays through (key presses faster
and slower than the tick rate, disconnects, refusals), the stored game and its comparison, the agent's latency."""

from __future__ import annotations

import json
import time

import pytest
import torch
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.db import EvaluationRow, TrajectoryRow
from app.main import create_app
from app.play import HUMAN, play_manager, single_threaded_executor
from app.service import AppService, decode_frames
from app.settings import Settings
from core.agents.registry import load_agent
from core.errors import Refused
from core.play import HUMAN_ACTIONS, HumanGame
from core.sim.constants import Action
from core.sim.dynamics import step as sim_step
from core.sim.layouts import load_layout
from core.sim.perturb import apply_perturbations, units_from_json
from core.sim.state import State, initial_state

AGENT = "coordination_ring/sp-s0"
RING = load_layout("coordination_ring")
READY_POT = [{"kind": "pot_onions", "x": 4, "y": 1, "count": 3}]
# Chef 1 of coordination_ring fetches a dish, waits at the pot of 3 onions until the soup is cooked, serves it: 20.
DELIVERY = (["left", "interact", "down", "right", "right", "up", "up", "right"] + ["stay"] * 13
            + ["interact", "down", "down", "left", "down", "interact"])
STAY = int(Action.STAY)
FAST_HZ = 15  # the highest tick rate, so the WebSocket games take about a second


class Idle:
    """A partner that always stays (the engine test's agent: the person's sequence alone decides the game)."""

    observes = False

    def check(self, layout) -> None:
        pass

    def to(self, device):
        return self

    def reset(self) -> None:
        pass

    def act(self, state, obs, sample):
        return torch.full((state.batch_size, 2), STAY, dtype=torch.long)


def _replay(layout, start: State, actions: list[tuple[int, int]]) -> tuple[list[State], int]:
    """The states and score of ``actions`` played from ``start`` by the simulator alone."""
    states, score, state = [start], 0, start
    for joint in actions:
        state, sparse, _ = sim_step(layout, state, torch.tensor([joint]))
        states.append(state)
        score += int(sparse.sum())
    return states, score


def _same_states(a: list[State], b: list[State]) -> bool:
    return all(torch.equal(getattr(x, name), getattr(y, name)) for x, y in zip(a, b, strict=True)
               for name in x.__dataclass_fields__)


def test_engine_plays_a_scripted_sequence_exactly_as_the_simulator_does() -> None:
    start = apply_perturbations(RING, initial_state(RING), units_from_json(READY_POT))
    game = HumanGame(RING, start, Idle(), human_index=1, steps=len(DELIVERY), seed=0)
    frames = [game.step(action) for action in DELIVERY]
    assert game.done and game.score == 20 and frames[-1]["score_so_far"] == 20 and frames[-1]["step"] == len(DELIVERY)
    assert frames[1]["chefs"][1]["held"] == "dish" and frames[21]["chefs"][1]["held"] == "soup"
    assert game.human_actions() == [int(HUMAN_ACTIONS[a]) for a in DELIVERY]
    assert all(joint[0] == STAY for joint in game.recording.actions)
    states, score = _replay(RING, start, game.recording.actions)
    assert score == 20 and game.recording.rewards == [0] * (len(DELIVERY) - 1) + [20]
    assert _same_states(game.recording.states, states)
    with pytest.raises(Refused, match="the game is over"):
        game.step("stay")


@pytest.fixture(scope="module")
def play_thread():
    """The server's play worker: one thread with one torch thread (two wait on each other when cores are busy)."""
    executor = single_threaded_executor()
    yield executor
    executor.shutdown()


def test_engine_with_an_agent_is_deterministic_for_a_seed_and_refuses_bad_input(play_thread) -> None:
    model, _ = load_agent(AGENT)
    games = [HumanGame(RING, initial_state(RING), model.eval(), human_index=0, steps=30, seed=seed)
             for seed in (3, 3, 4)]
    for game in games:
        play_thread.submit(lambda game=game: [game.step(a) for a in DELIVERY[:30] + ["stay"] * 3]).result()
    same, other = games[1].recording, games[2].recording
    assert games[0].recording.actions == same.actions and _same_states(games[0].recording.states, same.states)
    assert [a[1] for a in games[0].recording.actions] != [a[1] for a in other.actions]  # the agent's own draws
    states, score = _replay(RING, games[0].start_state, games[0].recording.actions)
    assert _same_states(games[0].recording.states, states) and score == games[0].score
    with pytest.raises(Refused, match="unknown action 'jump'"):
        HumanGame(RING, initial_state(RING), Idle(), human_index=0, steps=5).step("jump")
    with pytest.raises(Refused, match="human_index"):
        HumanGame(RING, initial_state(RING), Idle(), human_index=2, steps=5)


def test_agent_action_takes_under_20_ms_a_tick(play_thread) -> None:
    """The agent's action per tick, measured in the play worker thread as the server ticks it."""
    model, _ = load_agent(AGENT)
    game = HumanGame(RING, initial_state(RING), model.eval(), human_index=0, steps=200, seed=0)
    play_thread.submit(game.warm_up).result()
    for action in (DELIVERY * 8)[:200]:
        play_thread.submit(game.step, action).result()
    assert play_thread.submit(torch.get_num_threads).result() == 1 and torch.get_num_threads() >= 1
    ordered = sorted(game.agent_ms)
    p50, p95 = ordered[len(ordered) // 2], ordered[int(0.95 * len(ordered))]
    print(f"\nagent action per tick: p50 {p50:.2f} ms, p95 {p95:.2f} ms; whole tick p50 "
          f"{sorted(game.tick_ms)[len(ordered) // 2]:.2f} ms")
    assert p50 < 20.0 and p95 < 100.0


# ---------------------------------------------------------------------------------------------- the WebSocket


@pytest.fixture(scope="module")
def dashboard(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("play"), max_games=4, max_steps=60, start_viser=False,
                        max_play_sessions=2)
    service = AppService(settings)
    with TestClient(create_app(settings, service=service, jobs=False)) as client:
        yield client, service


def _count(service: AppService, table) -> int:
    with service.sessions() as session:
        return session.scalar(select(func.count()).select_from(table))


def _stored(service: AppService, trajectory_id: int) -> TrajectoryRow:
    with service.sessions() as session:
        return session.get(TrajectoryRow, trajectory_id)


def _play(ws, start: dict, presses: list[str] = ()) -> tuple[list[dict], dict]:
    """Start a game, send ``presses`` at once, and read frames until done."""
    ws.send_json({"type": "start", "tick_hz": FAST_HZ, **start})
    for press in presses:
        ws.send_json({"type": "action", "action": press})
    frames = []
    while True:
        message = ws.receive_json()
        if message["type"] != "frame":
            return frames, message
        frames.append(message)


def test_scripted_presses_over_the_websocket_give_the_engines_game(dashboard) -> None:
    client, service = dashboard
    start = {"agent": AGENT, "units": READY_POT, "human_index": 1, "steps": len(DELIVERY) + 3, "seed": 5,
             "queue": 32}
    before = _count(service, TrajectoryRow)
    with client.websocket_connect("/api/play") as ws:
        frames, done = _play(ws, start, DELIVERY)
    assert done["type"] == "done", done
    padded = DELIVERY + ["stay"] * 3
    assert [f["step"] for f in frames] == list(range(len(padded) + 1))
    assert [f["human_action"] for f in frames[1:]] == padded and done["dropped"] == 0
    row = _stored(service, done["trajectory_id"])
    assert (row.agent, row.partner, row.steps, row.units) == (AGENT, HUMAN, len(padded),
                                                              [{**READY_POT[0]}])
    assert [a[1] for a in row.actions] == [int(HUMAN_ACTIONS[a]) for a in padded]
    model, _ = service.model(AGENT)
    start_state = apply_perturbations(RING, initial_state(RING), units_from_json(READY_POT))
    engine = HumanGame(RING, start_state, model, human_index=1, steps=len(padded), seed=5)
    for action in padded:
        engine.step(action)
    assert row.actions == [list(a) for a in engine.recording.actions] and row.rewards == engine.recording.rewards
    stored = decode_frames(row.frames)
    assert _same_states([stored.index(t) for t in range(stored.batch_size)], engine.recording.states)
    assert done["score"] == engine.score == sum(row.rewards)
    assert service.frames(done["trajectory_id"])[-1]["score_so_far"] == done["score"]
    assert _count(service, TrajectoryRow) == before + 3  # the game and the two agent + agent games beside it
    comparison = done["comparison"]
    assert comparison["kitchen"] == "perturbed" and comparison["you_and_agent"] == done["score"]
    assert set(comparison["agent_and_agent"]) == {"perturbed", "clean"}
    perturbed = service.evaluation(comparison["agent_and_agent"]["perturbed"]["evaluation_id"])
    assert perturbed["units"] == [{**READY_POT[0]}] and perturbed["steps"] == len(padded) and perturbed["games"] == 4
    assert comparison["agent_and_agent"]["perturbed"]["mean"] == perturbed["mean"]
    print(f"\nWebSocket game: agent action p50 {done['latency_ms']['agent']['p50']} ms, "
          f"p95 {done['latency_ms']['agent']['p95']} ms")


def test_presses_slower_than_the_ticks_leave_stays_between(dashboard) -> None:
    client, service = dashboard
    with client.websocket_connect("/api/play") as ws:
        ws.send_json({"type": "start", "agent": AGENT, "steps": 6, "tick_hz": FAST_HZ})
        presses = {0: "down", 3: "interact"}  # sent as frame 0 and frame 3 arrive: played on ticks 1 and 4
        for _ in range(7):
            frame = ws.receive_json()
            assert frame["type"] == "frame"
            if frame["step"] in presses:
                ws.send_json({"type": "action", "action": presses[frame["step"]]})
        done = ws.receive_json()
    assert done["type"] == "done" and done["steps"] == 6
    row = _stored(service, done["trajectory_id"])
    assert row.agent == HUMAN and row.partner == AGENT  # the person played chef 0
    assert [a[0] for a in row.actions] == [int(Action.SOUTH), STAY, STAY, int(Action.INTERACT), STAY, STAY]


def test_the_queue_plays_presses_in_order_and_drops_beyond_its_bound(dashboard) -> None:
    _, service = dashboard
    manager = play_manager(service)
    session = manager.start({"type": "start", "agent": AGENT, "steps": 6, "queue": 3})
    seen = []
    unsubscribe = session.subscribe(seen.append)
    try:
        assert [session.press(a) for a in ("up", "left", "right", "down", "interact")] == [True] * 3 + [False] * 2
        assert session.dropped == 2 and session.queued == 3
        frames = [session.tick() for _ in range(4)]
        assert [f["human_action"] for f in frames] == ["up", "left", "right", "stay"]
        assert [f["queued"] for f in frames] == [2, 1, 0, 0] and frames[-1]["dropped"] == 2
        unsubscribe()
        session.tick()
        assert seen == frames
    finally:
        manager.release(session)


def test_disconnect_or_stop_mid_game_stores_nothing(dashboard) -> None:
    client, service = dashboard
    counts = _count(service, TrajectoryRow), _count(service, EvaluationRow)
    with client.websocket_connect("/api/play") as ws:
        ws.send_json({"type": "start", "agent": AGENT, "steps": 60, "tick_hz": FAST_HZ})
        ws.send_json({"type": "action", "action": "up"})
        assert [ws.receive_json()["step"] for _ in range(3)] == [0, 1, 2]
        ws.send_json({"type": "stop"})
        while (reply := ws.receive_json())["type"] == "frame":  # frames already on their way
            pass
        assert reply["type"] == "stopped" and reply["step"] >= 2
        ws.send_json({"type": "start", "agent": AGENT, "steps": 60, "tick_hz": FAST_HZ})  # the connection plays on
        assert [ws.receive_json()["step"] for _ in range(2)] == [0, 1]
    deadline = time.monotonic() + 5
    while play_manager(service).active() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert play_manager(service).active() == []  # the disconnected game no longer counts against the bound
    assert (_count(service, TrajectoryRow), _count(service, EvaluationRow)) == counts


def _python_agent(user_home) -> str:
    folder = user_home / "agents" / "coordination_ring"
    folder.mkdir(parents=True)
    (folder / "blackbox.json").write_text(json.dumps({"format": "python", "layout": "coordination_ring",
                                                      "name": "blackbox", "entry": "my_agents:make"}))
    return "coordination_ring/blackbox"


@pytest.mark.parametrize("start, message", [
    ({"agent": "nowhere/sp-s0"}, "unknown agent 'nowhere/sp-s0'"),
    ({}, "start needs an agent id"),
    ({"agent": AGENT, "steps": 61}, "steps must be an integer from 1 to 60, got 61"),
    ({"agent": AGENT, "steps": 0}, "steps must be an integer from 1 to 60"),
    ({"agent": AGENT, "units": [{"kind": "onion", "x": 1, "y": 1}]}, "is not a counter"),
    ({"agent": AGENT, "units": "onion"}, "units must be a JSON list"),
    ({"agent": AGENT, "human_index": 2}, "human_index must be an integer from 0 to 1"),
    ({"agent": AGENT, "tick_hz": 60}, "tick_hz must be a number of steps per second from 1 to 15"),
    ({"agent": AGENT, "layout": "cramped_room"}, "plays 'coordination_ring', not 'cramped_room'"),
    ({"agent": AGENT, "partner": "cross/sp-s0"}, "partner cross/sp-s0 plays 'cross'"),
    ({"agent": AGENT, "speed": 3}, "unknown field(s) 'speed'"),
    ("python", "never loaded by the dashboard"),
])
def test_bad_start_messages_get_an_error_naming_the_problem(dashboard, user_home, start, message) -> None:
    client, service = dashboard
    if start == "python":
        start = {"agent": _python_agent(user_home)}
    before = _count(service, TrajectoryRow)
    with client.websocket_connect("/api/play") as ws:
        ws.send_json({"type": "start", **start})
        reply = ws.receive_json()
        assert reply["type"] == "error" and message in reply["detail"], reply
    assert _count(service, TrajectoryRow) == before and play_manager(service).active() == []


def test_bad_messages_and_too_many_games_are_refused(dashboard) -> None:
    client, _ = dashboard
    with client.websocket_connect("/api/play") as ws:
        for text, message in (("{not json", "not JSON"), ('{"type": "start", "agent": "x", "steps": NaN}', "NaN"),
                              ('["start"]', "JSON objects"), ('{"type": "jump"}', "unknown message type 'jump'"),
                              ('{"type": "action", "action": "up"}', "no game is being played")):
            ws.send_text(text)
            reply = ws.receive_json()
            assert reply["type"] == "error" and message in reply["detail"], (text, reply)
        with client.websocket_connect("/api/play") as other, client.websocket_connect("/api/play") as third:
            for socket in (ws, other):
                socket.send_json({"type": "start", "agent": AGENT, "steps": 60, "tick_hz": 1})
                assert socket.receive_json()["step"] == 0
            ws.send_json({"type": "action", "action": "fly"})
            assert "unknown action 'fly'" in ws.receive_json()["detail"]
            ws.send_json({"type": "start", "agent": AGENT})
            assert "a game is being played on this connection" in ws.receive_json()["detail"]
            third.send_json({"type": "start", "agent": AGENT})
            reply = third.receive_json()
            assert reply["type"] == "error" and "max_play_sessions" in reply["detail"]


def test_the_comparison_is_evaluated_once_per_kitchen_and_an_unfinished_game_is_not_stored(dashboard) -> None:
    _, service = dashboard
    manager = play_manager(service)
    session = manager.start({"type": "start", "agent": AGENT, "steps": 5, "units": READY_POT, "seed": 9})
    try:
        with pytest.raises(Refused, match="the game is not over: 0 of 5 steps"):
            manager.finish(session)
    finally:
        manager.release(session)
    before = _count(service, EvaluationRow), _count(service, TrajectoryRow)
    first, again = manager.comparison(session.spec, 0), manager.comparison(session.spec, 40)
    assert (_count(service, EvaluationRow), _count(service, TrajectoryRow)) == (before[0] + 2, before[1] + 2)
    assert first["agent_and_agent"] == again["agent_and_agent"] and again["you_and_agent"] == 40
    clean = service.evaluate(AGENT, games=4, steps=5, seed=9)
    assert first["agent_and_agent"]["clean"]["mean"] == clean["mean"]


@pytest.mark.slow
def test_play_with_the_keyboard_in_the_browser(tmp_path) -> None:
    """The landing page's panel in headless Chromium: key presses on the canvas reach the game in order, the page
    does not scroll, and the result links the stored game."""
    import socket
    import threading

    import uvicorn

    from tests.cdp import Browser, find_chromium

    chromium = find_chromium()
    if chromium is None:
        pytest.skip("chromium is not installed")
    settings = Settings(data_dir=tmp_path, start_viser=False, max_games=4)
    service = AppService(settings)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(settings, service=service, jobs=False), host="127.0.0.1",
                                           port=port, log_level="warning"))
    threading.Thread(target=server.run, daemon=True).start()
    while not server.started:
        time.sleep(0.05)
    browser = Browser(chromium, width=1280, height=800)
    try:
        browser.navigate(f"http://127.0.0.1:{port}/", settle_s=2)
        browser.evaluate("$('play-steps').value = 12; $('play-hz').value = 15; $('play-chef').value = '1'; "
                         "$('play').scrollIntoView(); $('play-start').click()")
        time.sleep(0.2)
        assert browser.evaluate("document.activeElement.id") == "play-canvas"
        scrolled = browser.evaluate("$('side').scrollTop")
        keys = [("ArrowLeft", "ArrowLeft", 37), (" ", "Space", 32), ("ArrowDown", "ArrowDown", 40)]
        for key, code, number in keys:
            for kind in ("keyDown", "keyUp"):
                browser.call("Input.dispatchKeyEvent", type=kind, key=key, code=code, windowsVirtualKeyCode=number)
        deadline = time.monotonic() + 60
        while not browser.evaluate("$('play-result').innerText") and time.monotonic() < deadline:
            time.sleep(0.2)
        assert "you + agent" in browser.evaluate("$('play-result').innerText")
        assert browser.evaluate("$('side').scrollTop") == scrolled
        trajectory_id = int(browser.evaluate("$('play-result').querySelector('a').hash.split('=')[1]"))
        actions = [a[1] for a in _stored(service, trajectory_id).actions]
        first = next(t for t, action in enumerate(actions) if action != STAY)  # ticks may run before the first key
        assert len(actions) == 12 and actions[first:first + 3] == [int(Action.WEST), int(Action.INTERACT),
                                                                   int(Action.SOUTH)]
        assert set(actions[:first] + actions[first + 3:]) == {STAY}
    finally:
        browser.close()
        server.should_exit = True


def test_a_game_played_in_a_workspace_is_shown_live_in_its_3d_kitchen(tmp_path) -> None:
    """The page sends its workspace's id and key: every tick's frame reaches the workspace's scene; a wrong key is
    refused before the game starts."""
    from app.scene import start_scene
    from tests.test_dashboard_scene import free_port

    settings = Settings(data_dir=tmp_path, max_games=2, max_steps=20, start_viser=False)
    service = AppService(settings)
    server, scene = start_scene(service, host="127.0.0.1", port=free_port())
    try:
        with TestClient(create_app(settings, service=service, jobs=False)) as client:
            view = scene.view(server)
            ws = view.workspace
            shown: list[dict] = []
            ws.subscribe(lambda w, what: shown.append(w.live) if what == "frame" and w.live else None)
            start = {"agent": AGENT, "steps": 6, "workspace": ws.id}
            with client.websocket_connect("/api/play") as socket:
                frames, done = _play(socket, {**start, "workspace_key": "wrong"})
                assert frames == [] and done["type"] == "error" and "only its owner" in done["detail"]
            with client.websocket_connect("/api/play") as socket:
                frames, done = _play(socket, {**start, "workspace_key": ws.key}, ["up", "interact"])
            assert done["type"] == "done" and [f["step"] for f in shown] == list(range(7))
            chef = shown[-1]["chefs"][0]
            assert tuple(view.kitchen.chefs[0].body.position)[:2] == pytest.approx((chef["x"], -chef["y"]))
    finally:
        scene.close()
        server.stop()
