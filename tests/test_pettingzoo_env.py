"""The PettingZoo front end (core.sim.pettingzoo_env): PettingZoo's own API tests, and the same game as the
gymnasium env step by step."""

from __future__ import annotations

import random

import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from pettingzoo.test import api_test, parallel_api_test

from core.sim.env import OvercookedEnv
from core.sim.layouts import load_layout
from core.sim.pettingzoo_env import AGENTS, env, parallel_env
from tests.reference import random_state_dict

IGNORED_OPTION = "ignore:reset option"  # PettingZoo's API tests reset with options={"options": 1}


@pytest.mark.filterwarnings(IGNORED_OPTION)
@pytest.mark.parametrize("layout", ["cramped_room", "cross"])
def test_parallel_api_test_passes(layout):
    parallel_api_test(parallel_env(layout=layout, horizon=30), num_cycles=40)


@pytest.mark.filterwarnings(IGNORED_OPTION)
def test_aec_api_test_passes():
    api_test(env(layout="cramped_room", horizon=20), num_cycles=30)


def test_spaces_per_agent():
    par = parallel_env(layout="coordination_ring", horizon=10)
    layout = load_layout("coordination_ring")
    assert par.possible_agents == ["chef_0", "chef_1"]
    for agent in AGENTS:
        assert par.observation_space(agent).shape == (26, layout.height, layout.width)
        assert par.action_space(agent).n == 6
    assert par.state_space.shape == (2, 26, layout.height, layout.width)
    with pytest.raises(ValueError, match="unknown agent"):
        par.observation_space("chef_2")


def test_same_game_as_the_gymnasium_env():
    """A mid-game start played by both front ends with the same actions: same observations, rewards, infos,
    truncations and states, through the horizon."""
    layout = load_layout("cramped_room")
    horizon = 60
    start = random_state_dict(layout, random.Random(4))
    start["timestep"] = 12
    par = parallel_env(layout=layout, horizon=horizon, render_mode="ansi")
    gym_env = OvercookedEnv(layout, horizon, render_mode="ansi")
    obs, infos = par.reset(seed=1, options={"state": start})
    gym_obs, _ = gym_env.reset(seed=1, options={"state": start})
    for i, agent in enumerate(AGENTS):
        np.testing.assert_array_equal(obs[agent], gym_obs[i])
    rng = np.random.default_rng(0)
    shaped_total = 0.0
    for t in range(horizon - 12):
        joint = rng.choice(6, size=2, p=[0.14, 0.14, 0.14, 0.14, 0.09, 0.35])
        obs, rewards, terminations, truncations, infos = par.step(dict(zip(AGENTS, joint.tolist())))
        gym_obs, gym_reward, _, gym_trunc, gym_info = gym_env.step(joint)
        for i, agent in enumerate(AGENTS):
            np.testing.assert_array_equal(obs[agent], gym_obs[i])
            assert rewards[agent] == gym_reward
            assert terminations[agent] is False and truncations[agent] == gym_trunc
            assert infos[agent]["sparse_reward"] == gym_info["sparse_reward_by_agent"][i]
            assert infos[agent]["shaped_reward"] == gym_info["shaped_reward_by_agent"][i]
            shaped_total += infos[agent]["shaped_reward"]
        assert par.game_state.equal(gym_env.state) and par.state_dict() == gym_env.state_dict()
        np.testing.assert_array_equal(par.state(), gym_obs)
        assert par.render() == gym_env.render()
        assert gym_trunc == (t == horizon - 13)
    assert shaped_total > 0
    assert par.agents == []
    with pytest.raises(ResetNeeded):
        par.step(dict.fromkeys(AGENTS, 4))


def test_bad_actions_are_refused():
    par = parallel_env(layout="cramped_room", horizon=10)
    par.reset()
    for actions, message in [
        ({"chef_0": 0}, "both agents"),
        ({"chef_0": 0, "chef_1": 6}, "chef_1"),
        ({"chef_0": 1.5, "chef_1": 0}, "chef_0"),
        ([0, 1], "dict"),
    ]:
        with pytest.raises(ValueError, match=message):
            par.step(actions)
    assert par.game_state.timestep.item() == 0
    with pytest.warns(UserWarning, match="'states'"):
        par.reset(options={"states": []})
    with pytest.raises(ValueError, match="players"):
        par.reset(options={"state": {"objects": []}})
