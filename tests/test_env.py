"""The gymnasium front ends (core.sim.env): API conformance, spaces, autoreset, options, validation, seeding, and a
differential check of rewards, infos and observations against overcooked_ai (overcooked==0.2.1)."""

from __future__ import annotations

import random
import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from core.sim.constants import COOK_TIME, NUM_ACTIONS
from core.sim.encoding import encode
from core.sim.env import ENV_ID, OvercookedEnv, OvercookedVectorEnv, observation_high
from core.sim.layouts import LAYOUT_NAMES, load_layout
from core.sim.state import initial_state
from tests.reference import (
    normalise_state_dict,
    random_state_dict,
    reference_action,
    reference_encoding,
    reference_mdp,
)


def _as_numpy(x) -> np.ndarray:
    return x.cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def _random_actions(rng: np.random.Generator, num_envs: int) -> np.ndarray:
    """Random joint actions with INTERACT over-weighted, so that soups get cooked and delivered."""
    p = np.array([0.14, 0.14, 0.14, 0.14, 0.09, 0.35])
    return rng.choice(NUM_ACTIONS, size=(num_envs, 2), p=p)


def _start_dicts(layout, count: int, seed: int, timestep: int) -> list[dict]:
    rng = random.Random(seed)
    dicts = [random_state_dict(layout, rng) for _ in range(count)]
    for d in dicts:
        d["timestep"] = timestep
    return dicts


# ---------------------------------------------------------------------------------------------------- gymnasium API


@pytest.mark.parametrize("layout", ["cramped_room", "cross"])
def test_check_env_passes_without_warnings(layout):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # The raw env (its render modes can only be checked through a spec, so that check is skipped here) ...
        check_env(OvercookedEnv(layout), skip_render_check=True)
        # ... and the registered one, render modes included.
        check_env(gymnasium.make(ENV_ID, layout=layout).unwrapped)


def test_single_env_spaces_and_step_outputs():
    env = OvercookedEnv("cross", horizon=7)
    layout = load_layout("cross")
    assert env.action_space == gymnasium.spaces.MultiDiscrete([6, 6])
    assert env.observation_space.shape == (2, 26, layout.height, layout.width)
    assert env.observation_space.dtype == np.uint8
    assert env.observation_space.high.max() == COOK_TIME
    obs, info = env.reset(seed=1)
    assert obs.dtype == np.uint8 and obs in env.observation_space and info == {}
    np.testing.assert_array_equal(obs, encode(layout, initial_state(layout), horizon=7)[0].numpy())
    for t in range(1, 8):
        obs, reward, terminated, truncated, info = env.step(np.array([4, 4]))
        assert isinstance(reward, float) and reward == 0.0
        assert terminated is False and truncated is (t == 7)
        assert info["sparse_reward_by_agent"].shape == (2,) and info["shaped_reward_by_agent"].shape == (2,)
        np.testing.assert_array_equal(obs, encode(layout, env.state, horizon=7)[0].numpy())
    with pytest.raises(ResetNeeded):
        env.step(np.array([0, 0]))
    obs, _ = env.reset()
    assert env.state.timestep.item() == 0


def test_single_env_reset_with_state_dict_and_render():
    layout = load_layout("coordination_ring")
    start = _start_dicts(layout, 1, seed=3, timestep=10)[0]
    env = OvercookedEnv(layout, horizon=30, render_mode="ansi")
    obs, _ = env.reset(options={"state": start})
    assert normalise_state_dict(env.state_dict()) == normalise_state_dict(
        reference_state_dict_roundtrip(layout, start)
    )
    mdp = reference_mdp(layout)
    from overcooked.mdp.overcooked_mdp import OvercookedState

    np.testing.assert_array_equal(obs, reference_encoding(mdp, OvercookedState.from_dict(start), 30))
    text = env.render()
    assert isinstance(text, str) and text
    assert OvercookedEnv(layout).render() is None
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"states": [start]})
    with pytest.raises(ValueError):
        env.step(np.array([0, 6]))
    with pytest.raises(ValueError):
        env.step(np.array([0.0, 1.0]))
    with pytest.raises(ValueError):
        env.step(np.array([0, 1, 2]))


def reference_state_dict_roundtrip(layout, d: dict) -> dict:
    """``d`` as overcooked_ai itself writes it back (building the gridworld first configures its recipes)."""
    from overcooked.mdp.overcooked_mdp import OvercookedState

    reference_mdp(layout)
    return OvercookedState.from_dict(d).to_dict()


def test_gymnasium_make_and_make_vec():
    env = gymnasium.make(ENV_ID, layout="cramped_room", horizon=20)
    assert isinstance(env.unwrapped, OvercookedEnv) and env.unwrapped.horizon == 20
    obs, _ = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (2, 26, 4, 5)
    assert gymnasium.make(ENV_ID).unwrapped.layout.name == "coordination_ring"

    venv = gymnasium.make_vec(ENV_ID, num_envs=8, vectorization_mode="vector_entry_point", layout="cross")
    assert isinstance(venv, OvercookedVectorEnv) and venv.num_envs == 8 and venv.layout.name == "cross"
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (8, 2, 26, 7, 7)
    obs, reward, *_ = venv.step(venv.action_space.sample())
    assert reward.shape == (8,)
    # With a vector entry point it is make_vec's default; sync vectorisation of the single env also works.
    assert isinstance(gymnasium.make_vec(ENV_ID, num_envs=2), OvercookedVectorEnv)
    sync = gymnasium.make_vec(ENV_ID, num_envs=3, vectorization_mode="sync", layout="cross")
    obs, _ = sync.reset(seed=0)
    assert obs.shape == (3, 2, 26, 7, 7)
    sync.close()


# ---------------------------------------------------------------------------------------------------- vector env


@pytest.mark.parametrize("backend", ["numpy", "torch"])
@pytest.mark.parametrize("obs_dtype", [torch.uint8, torch.float32])
def test_vector_outputs_match_spaces(backend, obs_dtype):
    layout = load_layout("double_counters")
    n = 5
    env = OvercookedVectorEnv(layout, n, horizon=50, obs_dtype=obs_dtype, array_backend=backend)
    np_dtype = np.uint8 if obs_dtype == torch.uint8 else np.float32
    shape = (n, 2, 26, layout.height, layout.width)
    assert env.single_action_space == gymnasium.spaces.MultiDiscrete([6, 6])
    # gymnasium's batch of MultiDiscrete([6, 6]) (what SyncVectorEnv would declare): an int Box of 0..5
    assert env.action_space == batch_space(env.single_action_space, n)
    assert env.action_space.shape == (n, 2) and (env.action_space.low == 0).all() and (env.action_space.high == 5).all()
    assert env.single_observation_space.shape == shape[1:] and env.single_observation_space.dtype == np_dtype
    assert env.observation_space.shape == shape and env.observation_space.dtype == np_dtype
    assert (env.observation_space.low == 0).all()
    np.testing.assert_array_equal(env.single_observation_space.high, observation_high(layout))

    array_type = torch.Tensor if backend == "torch" else np.ndarray
    obs, info = env.reset(seed=0)
    assert isinstance(obs, array_type) and tuple(obs.shape) == shape and info == {}
    assert _as_numpy(obs) in env.observation_space
    env.action_space.seed(0)
    for _ in range(30):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        for value in (obs, reward, terminated, truncated, *info.values()):
            assert isinstance(value, array_type)
        assert _as_numpy(obs).dtype == np_dtype and _as_numpy(obs) in env.observation_space
        assert tuple(reward.shape) == (n,) and _as_numpy(reward).dtype == np.float32
        assert _as_numpy(terminated).dtype == np.bool_ and _as_numpy(truncated).dtype == np.bool_
        assert tuple(terminated.shape) == (n,) and tuple(truncated.shape) == (n,)
        assert set(info) == {"sparse_reward_by_agent", "shaped_reward_by_agent"}
        for key in info:
            assert tuple(info[key].shape) == (n, 2) and _as_numpy(info[key]).dtype == np.float32
        np.testing.assert_array_equal(_as_numpy(reward), _as_numpy(info["sparse_reward_by_agent"]).sum(1))
        expected = encode(layout, env.state, horizon=50, dtype=obs_dtype)
        np.testing.assert_array_equal(_as_numpy(obs), expected.numpy())
    if backend == "torch":  # torch actions are accepted as well
        obs, *_ = env.step(torch.zeros(n, 2, dtype=torch.long))
        assert obs.device == env.device


def test_copy_obs_false_returns_the_overwritten_buffer():
    layout = load_layout("cramped_room")
    actions = np.array([[0, 2], [1, 3]])
    shared = OvercookedVectorEnv(layout, 2, copy_obs=False)
    fresh = OvercookedVectorEnv(layout, 2)
    a, _ = shared.reset()
    b, *_ = shared.step(actions)
    assert np.shares_memory(a, b)
    np.testing.assert_array_equal(a, encode(layout, shared.state, horizon=400).numpy())
    c, _ = fresh.reset()
    d, *_ = fresh.step(actions)
    assert not np.shares_memory(c, d)
    np.testing.assert_array_equal(b, d)
    torch_shared = OvercookedVectorEnv(layout, 2, copy_obs=False, array_backend="torch")
    e, _ = torch_shared.reset()
    f, *_ = torch_shared.step(actions)
    assert e.data_ptr() == f.data_ptr()


def test_step_before_reset_raises():
    env = OvercookedVectorEnv("cramped_room", 2)
    with pytest.raises(ResetNeeded):
        env.step(np.zeros((2, 2), dtype=np.int64))
    with pytest.raises(ResetNeeded):
        OvercookedEnv("cramped_room").step(np.array([0, 0]))


def test_truncation_at_horizon_and_next_step_autoreset():
    layout = load_layout("coordination_ring")
    horizon, n = 5, 3
    env = OvercookedVectorEnv(layout, n, horizon=horizon)
    start_obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for episode in range(2):
        for t in range(1, horizon + 1):
            obs, reward, terminated, truncated, info = env.step(_random_actions(rng, n))
            assert not terminated.any()
            assert (truncated == (t == horizon)).all()
            assert env.timestep == t and (env.state.timestep == t).all()
            np.testing.assert_array_equal(obs, encode(layout, env.state, horizon=horizon).numpy())
        # the truncating step kept the final state (timestep == horizon); the next call resets, ignoring its
        # actions, and another `horizon` steps follow before the next truncation
        obs, reward, terminated, truncated, info = env.step(np.full((n, 2), 5))
        assert env.state.equal(initial_state(layout, n)) and env.timestep == 0
        np.testing.assert_array_equal(obs, start_obs)
        assert (reward == 0).all() and not terminated.any() and not truncated.any()
        assert (info["sparse_reward_by_agent"] == 0).all() and (info["shaped_reward_by_agent"] == 0).all()


def test_custom_start_states_are_used_for_autoresets_until_plain_reset():
    layout = load_layout("forced_coordination")
    n, horizon = 4, 12
    dicts = _start_dicts(layout, n, seed=5, timestep=9)
    env = OvercookedVectorEnv(layout, n, horizon=horizon)
    start_obs, _ = env.reset(options={"states": dicts})
    start_state = env.state
    expected = [normalise_state_dict(reference_state_dict_roundtrip(layout, d)) for d in dicts]
    assert [normalise_state_dict(d) for d in env.state_dicts()] == expected
    assert env.uses_custom_start and env.timestep == 9
    rng = np.random.default_rng(1)
    for _ in range(2):
        truncations = [env.step(_random_actions(rng, n))[3].all() for _ in range(horizon - 9)]
        assert truncations == [False] * (horizon - 10) + [True]
        obs, reward, _, truncated, _ = env.step(_random_actions(rng, n))  # autoreset to the custom states
        assert env.state.equal(start_state) and not truncated.any() and (reward == 0).all()
        np.testing.assert_array_equal(obs, start_obs)
        assert [normalise_state_dict(d) for d in env.state_dicts()] == expected

    # a batched State works the same way, and is copied (later changes to the caller's tensors do not leak in)
    other = OvercookedVectorEnv(layout, n, horizon=horizon)
    given = start_state.clone()
    obs, _ = other.reset(options={"state": given})
    given.pos.fill_(0)
    assert other.state.equal(start_state)
    np.testing.assert_array_equal(obs, start_obs)

    # a plain reset goes back to the standard start, for resets and autoresets alike
    env.reset()
    assert env.state.equal(initial_state(layout, n)) and not env.uses_custom_start
    for _ in range(horizon):
        env.step(_random_actions(rng, n))
    env.step(_random_actions(rng, n))
    assert env.state.equal(initial_state(layout, n))


def test_state_dicts_round_trip_through_reset():
    layout = load_layout("asymmetric_advantages")
    n = 6
    env = OvercookedVectorEnv(layout, n, horizon=400)
    env.reset()
    rng = np.random.default_rng(2)
    for _ in range(40):
        env.step(_random_actions(rng, n))
    copy = OvercookedVectorEnv(layout, n, horizon=400)
    copy.reset(options={"states": env.state_dicts()})
    assert copy.state.equal(env.state)
    actions = _random_actions(rng, n)
    a = env.step(actions)
    b = copy.step(actions)
    for x, y in zip(a[:4], b[:4]):
        np.testing.assert_array_equal(x, y)
    assert copy.state.equal(env.state)
    # overcooked_ai OvercookedState objects are accepted too
    from overcooked.mdp.overcooked_mdp import OvercookedState

    third = OvercookedVectorEnv(layout, n, horizon=400)
    third.reset(options={"states": [OvercookedState.from_dict(d) for d in env.state_dicts()]})
    assert third.state.equal(env.state)


def _snapshot(env: OvercookedVectorEnv):
    return env.state, env.timestep, env._start_state, env.np_random.bit_generator.state


def _assert_unchanged(env: OvercookedVectorEnv, snap) -> None:
    state, timestep, start, rng_state = snap
    assert env.state is state and env.state.equal(state) and env.timestep == timestep
    assert env._start_state is start
    assert env.np_random.bit_generator.state == rng_state


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_bad_actions_raise_and_change_nothing(backend):
    layout = load_layout("cramped_room")
    n = 3
    env = OvercookedVectorEnv(layout, n, horizon=10, array_backend=backend)
    twin = OvercookedVectorEnv(layout, n, horizon=10, array_backend=backend)
    env.reset(seed=0)
    twin.reset(seed=0)
    rng = np.random.default_rng(3)
    for _ in range(4):
        actions = _random_actions(rng, n)
        env.step(actions)
        twin.step(actions)
    snap = _snapshot(env)
    bad = [
        (np.zeros((n,), dtype=np.int64), "shape"),
        (np.zeros((n, 3), dtype=np.int64), "shape"),
        (np.zeros((n + 1, 2), dtype=np.int64), "shape"),
        (np.full((n, 2), 6), "0..5"),
        (np.full((n, 2), -1), "0..5"),
        (np.zeros((n, 2), dtype=np.float32), "integers"),
        (np.zeros((n, 2), dtype=bool), "integers"),
        ([[0, 1], [2]], "actions"),
        (torch.full((n, 2), 6), "0..5"),
        (torch.zeros(n, 2), "integers"),
        (torch.zeros(n, 1, dtype=torch.long), "shape"),
    ]
    for actions, message in bad:
        with pytest.raises(ValueError, match=message):
            env.step(actions)
        _assert_unchanged(env, snap)
    # and the env goes on exactly like one that never saw the bad actions
    for _ in range(8):
        actions = _random_actions(rng, n)
        a, b = env.step(actions), twin.step(actions)
        for x, y in zip(a[:4], b[:4]):
            np.testing.assert_array_equal(_as_numpy(x), _as_numpy(y))
        assert env.state.equal(twin.state)


def test_bad_reset_options_raise_and_change_nothing():
    layout = load_layout("coordination_ring")
    n, horizon = 3, 30
    env = OvercookedVectorEnv(layout, n, horizon=horizon)
    good = _start_dicts(layout, n, seed=7, timestep=4)
    env.reset(seed=11, options={"states": good})
    rng = np.random.default_rng(4)
    for _ in range(3):
        env.step(_random_actions(rng, n))
    snap = _snapshot(env)

    def bad_dicts(edit):
        dicts = [dict(d, players=[dict(p) for p in d["players"]]) for d in good]
        edit(dicts)
        return dicts

    counter = layout.counters[0]
    cases = [
        ({"states": good[:2]}, "has 2 state dicts"),
        ({"states": good + good[:1]}, "has 4 state dicts"),
        ({"states": good[0]}, "list"),
        ({"states": bad_dicts(lambda ds: ds[1]["players"][0].update(position=counter))}, "state 1, player 0"),
        ({"states": bad_dicts(lambda ds: ds[2]["players"][1].update(orientation=(1, 1)))}, "orientation"),
        ({"states": bad_dicts(lambda ds: ds[0].pop("players"))}, "state 0"),
        ({"states": bad_dicts(lambda ds: ds[0].update(objects=[{"name": "tomato", "position": counter}]))}, "tomato"),
        ({"states": bad_dicts(lambda ds: ds[1].update(timestep=horizon))}, "got 30 for game 1"),
        ({"states": bad_dicts(lambda ds: [d.update(timestep=horizon) for d in ds])}, "start timesteps"),
        ({"states": [1, 2, 3]}, "state 0"),
        ({"state": initial_state(layout, n + 1)}, "shape"),
        ({"state": "not a state"}, "State"),
        ({"state": initial_state(layout, n), "states": good}, "not both"),
        ({"seed": 3}, "unknown reset option"),
    ]
    wrong_cell = initial_state(layout, n)
    wrong_cell.pos[1, 0] = layout.cell_index(counter)
    cases.append(({"state": wrong_cell}, "state 1: a chef stands on a cell that is not floor"))
    same_cell = initial_state(layout, n)
    same_cell.pos[2, 1] = same_cell.pos[2, 0]
    cases.append(({"state": same_cell}, "state 2: both chefs"))
    floating = initial_state(layout, n)
    floating.held = floating.held.float()
    cases.append(({"state": floating}, "integer dtype"))
    bad_tick = initial_state(layout, n)
    bad_tick.pot_tick[0, layout.cell_index(layout.pots[0])] = 5
    cases.append(({"state": bad_tick}, "no soup"))
    for options, message in cases:
        with pytest.raises(ValueError, match=message):
            env.reset(seed=99, options=options)
        _assert_unchanged(env, snap)
    # the remembered start states survive the failed resets: the autoreset still returns to them
    while not env.step(_random_actions(rng, n))[3].all():
        pass
    env.step(_random_actions(rng, n))
    expected = [normalise_state_dict(reference_state_dict_roundtrip(layout, d)) for d in good]
    assert [normalise_state_dict(d) for d in env.state_dicts()] == expected


def test_seeding_is_reproducible():
    layout = load_layout("matrix")
    n = 4

    def rollout(seed):
        env = OvercookedVectorEnv(layout, n, horizon=25)
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        draws = env.np_random.integers(0, 1 << 30, size=4)
        out = [obs]
        for _ in range(30):  # crosses one autoreset
            obs, reward, _, truncated, info = env.step(env.action_space.sample())
            out += [obs, reward, truncated, info["shaped_reward_by_agent"]]
        return draws, out

    draws_a, a = rollout(123)
    draws_b, b = rollout(123)
    draws_c, c = rollout(456)
    np.testing.assert_array_equal(draws_a, draws_b)
    assert not np.array_equal(draws_a, draws_c)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    # the game itself is deterministic: the same actions give the same games whatever the seed
    env1, env2 = OvercookedVectorEnv(layout, n), OvercookedVectorEnv(layout, n)
    o1, _ = env1.reset(seed=1)
    o2, _ = env2.reset(seed=2)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(5)
    for _ in range(10):
        actions = _random_actions(rng, n)
        np.testing.assert_array_equal(env1.step(actions)[0], env2.step(actions)[0])
    # a seeded reset of the single env gives the same np_random stream every time
    single = OvercookedEnv("matrix")
    single.reset(seed=9)
    x = single.np_random.random(3)
    single.reset(seed=9)
    np.testing.assert_array_equal(x, single.np_random.random(3))


def test_render_ansi():
    env = OvercookedVectorEnv("cross", 2, render_mode="ansi")
    env.reset()
    frames = env.render()
    assert isinstance(frames, tuple) and len(frames) == 2 and all(isinstance(f, str) and f for f in frames)
    assert OvercookedVectorEnv("cross", 2).render() is None
    with pytest.raises(ValueError):
        OvercookedVectorEnv("cross", 2, render_mode="human")


def test_constructor_validation():
    with pytest.raises(ValueError, match="unknown layout"):
        OvercookedVectorEnv("no_such_kitchen", 2)
    with pytest.raises(ValueError, match="num_envs"):
        OvercookedVectorEnv("cross", 0)
    with pytest.raises(ValueError, match="horizon"):
        OvercookedVectorEnv("cross", 2, horizon=0)
    with pytest.raises(ValueError, match="array_backend"):
        OvercookedVectorEnv("cross", 2, array_backend="jax")
    env = OvercookedVectorEnv(load_layout("cross"), 2, obs_dtype=np.float32)
    assert env.obs_dtype == torch.float32 and env.single_observation_space.dtype == np.float32


# ---------------------------------------------------------------------------------------------------- vs overcooked_ai


class ReferenceBatch:
    """overcooked_ai games played with the vector env's contract (shared clock, NEXT_STEP autoreset)."""

    def __init__(self, layout, start_dicts, horizon, num_envs):
        from overcooked.mdp.overcooked_mdp import OvercookedState

        self.mdp = reference_mdp(layout)
        self.horizon = horizon
        if start_dicts is None:
            self.starts = [self.mdp.get_standard_start_state() for _ in range(num_envs)]
        else:
            self.starts = [OvercookedState.from_dict(d) for d in start_dicts]
        self.states = [s.deepcopy() for s in self.starts]
        self.pending = False

    def obs(self):
        return np.stack([reference_encoding(self.mdp, s, self.horizon) for s in self.states])

    def step(self, actions):
        n = len(self.states)
        if self.pending:
            self.states = [s.deepcopy() for s in self.starts]
            self.pending = False
            zeros = np.zeros((n, 2))
            return self.obs(), np.zeros(n), np.zeros(n, dtype=bool), zeros, zeros
        sparse, shaped = np.zeros((n, 2)), np.zeros((n, 2))
        for b in range(n):
            joint = tuple(reference_action(int(a)) for a in actions[b])
            self.states[b], infos = self.mdp.get_state_transition(self.states[b], joint)
            sparse[b], shaped[b] = infos["sparse_reward_by_agent"], infos["shaped_reward_by_agent"]
        truncated = np.array([s.timestep >= self.horizon for s in self.states])
        self.pending = bool(truncated.all())
        return self.obs(), sparse.sum(1), truncated, sparse, shaped


def _play_against_reference(layout_name, *, num_envs, horizon, start_timestep, steps, seed, backend):
    layout = load_layout(layout_name)
    env = OvercookedVectorEnv(layout, num_envs, horizon=horizon, array_backend=backend)
    if start_timestep is None:
        obs, _ = env.reset(seed=seed)
        ref = ReferenceBatch(layout, None, horizon, num_envs)
    else:
        dicts = _start_dicts(layout, num_envs, seed=seed, timestep=start_timestep)
        obs, _ = env.reset(seed=seed, options={"states": dicts})
        ref = ReferenceBatch(layout, dicts, horizon, num_envs)
    np.testing.assert_array_equal(_as_numpy(obs), ref.obs())
    rng = np.random.default_rng(seed)
    totals = np.zeros(2)
    truncations = 0
    for t in range(steps):
        actions = _random_actions(rng, num_envs)
        obs, reward, terminated, truncated, info = env.step(actions)
        ref_obs, ref_reward, ref_truncated, ref_sparse, ref_shaped = ref.step(actions)
        where = f"{layout_name} step {t}"
        np.testing.assert_array_equal(_as_numpy(reward), ref_reward, err_msg=where)
        np.testing.assert_array_equal(_as_numpy(info["sparse_reward_by_agent"]), ref_sparse, err_msg=where)
        np.testing.assert_array_equal(_as_numpy(info["shaped_reward_by_agent"]), ref_shaped, err_msg=where)
        np.testing.assert_array_equal(_as_numpy(truncated), ref_truncated, err_msg=where)
        assert not _as_numpy(terminated).any()
        np.testing.assert_array_equal(_as_numpy(obs), ref_obs, err_msg=where)
        if t % 25 == 0:
            assert [normalise_state_dict(d) for d in env.state_dicts()] == [
                normalise_state_dict(s.to_dict()) for s in ref.states
            ], where
        totals += [ref_sparse.sum(), ref_shaped.sum()]
        truncations += int(ref_truncated.all())
    return totals, truncations


@pytest.mark.parametrize("layout_name", LAYOUT_NAMES)
@pytest.mark.slow
def test_matches_overcooked_ai_from_random_start_states(layout_name):
    """~200 random joint actions from random mid-game states, crossing urgency, truncations and autoresets."""
    totals, truncations = _play_against_reference(
        layout_name, num_envs=4, horizon=90, start_timestep=25, steps=200, seed=LAYOUT_NAMES.index(layout_name),
        backend="numpy",
    )
    assert truncations == 3  # 65-step episodes plus one autoreset step each: truncations at steps 64, 130, 196
    assert totals[1] > 0  # shaped rewards happened (sparse ones depend on luck, checked over all layouts below)


def test_matches_overcooked_ai_from_the_standard_start_torch_backend():
    totals, truncations = _play_against_reference(
        "cramped_room", num_envs=6, horizon=120, start_timestep=None, steps=200, seed=0, backend="torch"
    )
    assert truncations == 1 and totals[1] > 0


def test_reference_comparison_sees_deliveries():
    """The differential tests above are only meaningful if soups get delivered: check one run that does."""
    totals, _ = _play_against_reference(
        "cramped_room", num_envs=8, horizon=400, start_timestep=0, steps=120, seed=1, backend="numpy"
    )
    assert totals[0] > 0


# ---------------------------------------------------------------------------------------------------- own clocks


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_mixed_timestep_starts_match_each_game_stepped_alone(backend):
    """Start states at different timesteps: each game truncates at its own horizon and autoresets alone, exactly
    as the pure step function plays it game by game (states, rewards, infos, truncations, observations)."""
    from core.sim.dynamics import step as sim_step
    from core.sim.interop import state_from_dicts

    layout = load_layout("cramped_room")
    horizon = 12
    timesteps = [0, 5, 11, 9, 11]
    dicts = _start_dicts(layout, len(timesteps), seed=21, timestep=0)
    for d, t in zip(dicts, timesteps):
        d["timestep"] = t
    env = OvercookedVectorEnv(layout, len(timesteps), horizon=horizon, array_backend=backend)
    obs, _ = env.reset(options={"states": dicts})
    np.testing.assert_array_equal(env.timesteps, timesteps)
    with pytest.raises(ValueError, match="different timesteps"):
        _ = env.timestep
    starts = [state_from_dicts(layout, [d]) for d in dicts]
    games = [s.clone() for s in starts]
    pending = [False] * len(games)
    rng = np.random.default_rng(8)
    truncations = np.zeros(len(games), dtype=int)
    for t in range(30):
        actions = _random_actions(rng, len(games))
        obs, reward, terminated, truncated, info = env.step(actions)
        for b in range(len(games)):
            if pending[b]:  # the autoreset step of this game alone
                games[b], sparse, shaped, trunc = starts[b].clone(), np.zeros(2), np.zeros(2), False
                pending[b] = False
            else:
                games[b], s, h = sim_step(layout, games[b], torch.as_tensor(actions[b : b + 1]))
                sparse, shaped = s[0].numpy(), h[0].numpy()
                trunc = pending[b] = int(games[b].timestep[0]) >= horizon
            where = f"step {t}, game {b}"
            assert env.state.index(b).equal(games[b]), where
            assert env.timesteps[b] == int(games[b].timestep[0]), where
            assert bool(_as_numpy(truncated)[b]) == trunc and not _as_numpy(terminated)[b], where
            assert _as_numpy(reward)[b] == sparse.sum(), where
            np.testing.assert_array_equal(_as_numpy(info["sparse_reward_by_agent"])[b], sparse, err_msg=where)
            np.testing.assert_array_equal(_as_numpy(info["shaped_reward_by_agent"])[b], shaped, err_msg=where)
            np.testing.assert_array_equal(
                _as_numpy(obs)[b], encode(layout, games[b], horizon=horizon)[0].numpy(), err_msg=where
            )
            truncations[b] += trunc
        np.testing.assert_array_equal(env.autoreset_pending, pending)
    # the games' episodes have different lengths (12 - start timestep, plus one autoreset step each)
    np.testing.assert_array_equal(truncations, [2, 3, 15, 7, 15])
