"""overcooked_ai trajectory JSON out and in (core.sim.trajectory_files), checked against the reference package
(overcooked==0.2.1): exported games load with its state classes and replay to the same states in its mdp;
reference-made games import and round-trip; the CLI's --save-trajectory and the dashboard's export/import routes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.db import TrajectoryRow
from app.jobs import JobManager
from app.main import create_app
from app.service import AppService
from app.settings import Settings
from core.agents.rollout import rollout
from core.agents.scripted import ScriptedPair
from core.sim import trajectory_files
from core.sim.interop import state_to_dicts
from core.sim.layouts import load_layout
from core.sim.state import initial_state
from core.sim.trajectory_files import (
    infer_joint_actions,
    load_overcooked_json,
    trajectory_from_overcooked,
    trajectory_to_overcooked,
)
from tests.reference import normalise_state_dict, reference_action, reference_mdp


def _played(layout_name: str, steps: int, seed: int = 0):
    """A game of the scripted pair (with some random actions): its states, joint actions and team rewards."""
    layout = load_layout(layout_name)
    states, actions, rewards = [], [], []

    def hook(_t, before, _obs, joint, sparse, _shaped):
        states.append(before)
        actions.append(tuple(joint[0].tolist()))
        rewards.append(int(sparse.sum()))

    final = rollout(layout, ScriptedPair(layout, epsilon=0.15, seed=seed), initial_state(layout), steps=steps,
                    horizon=steps, hook=hook)
    return layout, [*states, final], actions, rewards


@pytest.fixture(scope="module")
def played():
    layout, states, actions, rewards = _played("cramped_room", 150)
    assert sum(rewards) > 0  # deliveries happen, so the replay below checks sparse rewards too
    return layout, states, actions, rewards


def _reference_joint(pair):
    from overcooked.mdp.actions import Action

    return tuple(Action.INTERACT if a == "interact" else tuple(a) for a in pair)


def test_export_loads_and_replays_in_the_reference(played):
    from overcooked.mdp.overcooked_mdp import OvercookedGridworld, OvercookedState

    layout, states, actions, rewards = played
    document = json.loads(json.dumps(trajectory_to_overcooked(layout, states, actions, rewards,
                                                              metadata={"agent": "scripted"}, horizon=400)))
    assert document["ep_lengths"] == [150] and document["ep_returns"] == [sum(rewards)]
    assert document["env_params"][0]["horizon"] == 400 and document["metadatas"][0]["agent"] == "scripted"
    mdp = reference_mdp(layout)  # (configures the reference's recipes, which its state classes need)
    ref_states = [OvercookedState.from_dict(d) for d in document["ep_states"][0]]
    ref_states.append(OvercookedState.from_dict(document["metadatas"][0]["final_state"]))
    # the kitchen: the reference's own constructor rebuilds the same gridworld from mdp_params
    params = document["mdp_params"][0]
    rebuilt = OvercookedGridworld(**{**params, "start_player_positions": [tuple(p) for p in params["start_player_positions"]]})
    assert rebuilt.terrain_mtx == mdp.terrain_mtx and rebuilt.start_player_positions == mdp.start_player_positions
    assert rebuilt.layout_name == layout.name and rebuilt.old_dynamics
    # every step replayed by the reference mdp gives the next state in the file and its reward
    state = ref_states[0]
    for t, pair in enumerate(document["ep_actions"][0]):
        joint = _reference_joint(pair)
        assert joint == tuple(reference_action(a) for a in actions[t])
        state, infos = mdp.get_state_transition(state, joint)
        assert normalise_state_dict(state.to_dict()) == normalise_state_dict(ref_states[t + 1].to_dict()), t
        assert sum(infos["sparse_reward_by_agent"]) == document["ep_rewards"][0][t]


def _reference_trajectory(layout_name: str, steps: int, seed: int) -> dict:
    """A trajectory made by the reference package alone (random joint actions), in its JSON format, no final state."""
    layout = load_layout(layout_name)
    mdp = reference_mdp(layout)
    rng = np.random.default_rng(seed)
    state = mdp.get_standard_start_state()
    states, actions, rewards = [], [], []
    for _ in range(steps):
        joint = tuple(reference_action(int(a)) for a in rng.choice(6, size=2, p=[0.15] * 4 + [0.1, 0.3]))
        states.append(state.to_dict())
        actions.append(joint)
        state, infos = mdp.get_state_transition(state, joint)
        rewards.append(sum(infos["sparse_reward_by_agent"]))
    document = {"ep_states": [states], "ep_actions": [actions], "ep_rewards": [rewards],
                "ep_dones": [[False] * (steps - 1) + [True]], "ep_returns": [sum(rewards)], "ep_lengths": [steps],
                "mdp_params": [mdp.mdp_params], "env_params": [{"horizon": steps}]}
    return json.loads(json.dumps(document)), state


def test_import_of_a_reference_trajectory_round_trips():
    document, final = _reference_trajectory("coordination_ring", 80, seed=3)
    layout, states, actions, rewards, metadata = load_overcooked_json(json.dumps(document))
    assert layout.rows == load_layout("coordination_ring").rows and metadata["horizon"] == 80
    dicts = state_to_dicts(layout, states)
    assert len(dicts) == 81
    expected = [normalise_state_dict(d) for d in document["ep_states"][0]] + [normalise_state_dict(final.to_dict())]
    assert [normalise_state_dict(d) for d in dicts] == expected
    assert rewards == document["ep_rewards"][0]
    assert [_reference_joint(p) for p in document["ep_actions"][0]] == [
        tuple(reference_action(a) for a in joint) for joint in actions]
    again = trajectory_to_overcooked(layout, states, actions, rewards, metadata=metadata)
    assert [normalise_state_dict(d) for d in again["ep_states"][0]] == expected[:-1]
    assert again["ep_actions"][0] == document["ep_actions"][0] and again["ep_rewards"] == document["ep_rewards"]
    back = trajectory_from_overcooked(json.loads(json.dumps(again)))
    assert back[1].equal(states) and back[2] == actions


def test_inferred_actions_replay_the_same_states(played):
    layout, states, actions, rewards = played
    inferred = infer_joint_actions(layout, states, rewards)
    document = trajectory_to_overcooked(layout, states, inferred, rewards)
    _, replayed, *_ = trajectory_from_overcooked(document)  # the import replays every step and compares
    assert replayed.equal(trajectory_files.State.cat(states))
    # they differ from the played ones only where the game cannot tell (e.g. a chef walking into a counter)
    assert sum(a == b for a, b in zip(inferred, actions)) > len(actions) // 2


def _refused_by(document, message, **kwargs):
    with pytest.raises(ValueError, match=message):
        load_overcooked_json(json.dumps(document), **kwargs)


def test_imports_refuse_what_does_not_apply(played, monkeypatch):
    layout, states, actions, rewards = played
    good = json.loads(json.dumps(trajectory_to_overcooked(layout, states[:21], actions[:20], rewards[:20])))

    def edited(edit):
        document = json.loads(json.dumps(good))
        edit(document)
        return document

    params = good["mdp_params"][0]
    tomato_terrain = [row[:] for row in params["terrain"]]
    tomato_terrain[1][0] = "T"
    _refused_by(edited(lambda d: d["mdp_params"][0].update(terrain=tomato_terrain)), "tomato")
    _refused_by(edited(lambda d: d["mdp_params"][0].update(start_all_orders=[{"ingredients": ["tomato"]}])), "tomato")
    _refused_by(edited(lambda d: d["mdp_params"][0].update(old_dynamics=False)), "old_dynamics")
    _refused_by(edited(lambda d: d["mdp_params"][0].update(start_bonus_orders=[{"ingredients": ["onion"]}])),
                "bonus orders")
    _refused_by(edited(lambda d: d["ep_states"][0][5]["players"][0].update(position=[0, 0])), "state 5, player 0")
    _refused_by(edited(lambda d: d["ep_states"][0][7].update(timestep=99)), "step 6")
    _refused_by(edited(lambda d: d["ep_rewards"][0].__setitem__(3, 20)), "step 3: the recorded reward")
    _refused_by(edited(lambda d: d["ep_actions"][0].__setitem__(2, ["north", [0, 0]])), "step 2, chef 0")
    _refused_by(edited(lambda d: d["ep_actions"][0].pop()), "20 states, 19 actions")
    _refused_by(edited(lambda d: d["mdp_params"][0].update(terrain=None, layout_name="atlantis")), "atlantis")
    _refused_by(edited(lambda d: d["metadatas"][0]["final_state"].update(timestep=3)), "final_state")
    two = edited(lambda d: [d[k].append(d[k][0]) for k in ("ep_states", "ep_actions", "ep_rewards", "mdp_params")])
    _refused_by(two, "2 episodes")
    assert load_overcooked_json(json.dumps(two), episode=1)[3] == rewards[:20]
    monkeypatch.setattr(trajectory_files, "MAX_TRAJECTORY_STEPS", 19)
    _refused_by(good, "20 steps; at most 19")
    monkeypatch.setattr(trajectory_files, "MAX_TRAJECTORY_BYTES", 1000)
    _refused_by(good, "at most 1000 are accepted")
    _refused_by([], "JSON object")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_overcooked_json("{")


def test_cli_play_saves_a_trajectory(tmp_path):
    from typer.testing import CliRunner

    from app.cli import app

    out = tmp_path / "game.json"
    result = CliRunner().invoke(app, ["play", "--layout", "cramped_room", "--steps", "40", "--every", "40",
                                      "--save-trajectory", str(out)])
    assert result.exit_code == 0, result.output
    layout, states, _, _, metadata = load_overcooked_json(out.read_text())
    assert layout.name == "cramped_room" and states.batch_size == 41 and metadata["source"] == "batlab play"
    assert metadata["horizon"] == 400
    refused = CliRunner().invoke(app, ["play", "--steps", "3", "--save-trajectory", str(tmp_path / "game.pkl")])
    assert refused.exit_code != 0 and ".json" in refused.output and not (tmp_path / "game.pkl").exists()


# ---------------------------------------------------------------------------------------------------- dashboard


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("dashboard"), max_games=4, max_steps=60, start_viser=False)
    service = AppService(settings)
    JobManager(service, start=False)
    with TestClient(create_app(settings, service=service)) as test_client:
        yield test_client


def test_api_export_and_import(client):
    from overcooked.mdp.overcooked_mdp import OvercookedState

    reference_mdp(load_layout("coordination_ring"))  # configures the reference's recipes
    evaluation = client.post("/api/evaluations", json={"agent": "coordination_ring/sp-s0", "games": 2, "steps": 60})
    assert evaluation.status_code == 201
    trajectory_id = evaluation.json()["trajectory_id"]
    response = client.get(f"/api/trajectories/{trajectory_id}/overcooked")
    assert response.status_code == 200 and "attachment" in response.headers["content-disposition"]
    document = response.json()
    assert document["metadatas"][0]["actions"] == "recorded" and document["ep_lengths"] == [60]
    assert all(OvercookedState.from_dict(d).timestep == t for t, d in enumerate(document["ep_states"][0]))
    frames = client.get(f"/api/trajectories/{trajectory_id}/frames").json()

    imported = client.post("/api/trajectories/import", content=response.content)
    assert imported.status_code == 201, imported.text
    body = imported.json()
    assert body["agent"] == "imported" and body["layout"] == "coordination_ring" and body["steps"] == 60
    assert body["score_so_far"] == client.get(f"/api/trajectories/{trajectory_id}").json()["score_so_far"]
    again = client.get(f"/api/trajectories/{body['id']}/frames").json()
    assert again == frames  # the dashboard replays the imported game frame for frame
    assert client.get(f"/api/trajectories/{body['id']}/overcooked").json()["ep_states"] == document["ep_states"]
    assert client.get("/api/trajectories/999999/overcooked").status_code == 404
    # a game stored before actions were kept: reconstructed actions that replay it exactly
    service = client.app.state.service
    with service.sessions() as session:
        session.get(TrajectoryRow, trajectory_id).actions = None
        session.commit()
    old = client.get(f"/api/trajectories/{trajectory_id}/overcooked").json()
    assert old["metadatas"][0]["actions"] == "reconstructed from the states"
    assert old["ep_states"] == document["ep_states"] and trajectory_from_overcooked(old)[3] == old["ep_rewards"][0]


def test_api_import_refusals_store_nothing(client, monkeypatch):
    document, _ = _reference_trajectory("cramped_room", 10, seed=1)
    first = client.post("/api/trajectories/import", json=document)
    assert first.status_code == 201
    next_id = first.json()["id"] + 1
    unknown = json.loads(json.dumps(document))
    unknown["mdp_params"][0]["terrain"][0][0] = "P"  # a kitchen batlab does not have (a pot in a corner)
    unknown["mdp_params"][0]["layout_name"] = "my_kitchen"
    cases = [(unknown, "my_kitchen"), ({"ep_states": []}, "0 episodes"), ([1, 2], "JSON object")]
    for body, message in cases:
        response = client.post("/api/trajectories/import", json=body)
        assert response.status_code == 400 and message in response.json()["detail"], response.text
    response = client.post("/api/trajectories/import", content=b"not json")
    assert response.status_code == 400 and "not valid JSON" in response.json()["detail"]
    monkeypatch.setattr("app.api.trajectories.MAX_TRAJECTORY_BYTES", 100)
    response = client.post("/api/trajectories/import", json=document)
    assert response.status_code == 400 and "over 100 bytes" in response.json()["detail"]
    assert client.get(f"/api/trajectories/{next_id}").status_code == 404
