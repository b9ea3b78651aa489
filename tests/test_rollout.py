"""Tests of the Policy protocol and the shared rollout loop, and the pins that keep the refactor onto them exact.

The pinned values (``PINNED_*``) were computed by the code before the refactor (commit 9efae71: the planner in
core/sim/scripted.py, evaluate/PPO/imitation each with their own loop), with one torch thread, on the development
machine; the digests are of integer tensors (actions, observations, states), the losses and weight sums are floats
compared to 1e-6. Any change in what is played, sampled or recorded, or in the order of the generators' draws,
changes them.
"""

from __future__ import annotations

import hashlib

import pytest
import torch

from core.agents.network import ActorCritic, NetworkConfig
from core.agents.policy import ActionSampler, CrossPlay, LogitsPolicy, Policy, RandomPolicy, act_from_logits
from core.agents.registry import load_agent
from core.agents.rollout import rollout
from core.agents.scripted import ScriptedPair
from core.attack.trajectories import collect_trajectories
from core.eval import evaluate
from core.sim.constants import NUM_ACTIONS, Action
from core.sim.dynamics import step
from core.sim.encoding import encode
from core.sim.layouts import load_layout
from core.sim.state import State, initial_state
from core.training.imitation import scripted_dataset
from core.training.ppo import PPOConfig, PPOTrainer

RING = load_layout("coordination_ring")


def _digest(tensor: torch.Tensor) -> str:
    t = tensor.detach().cpu().contiguous()
    return hashlib.sha256(t.numpy().tobytes() + str(t.dtype).encode() + str(tuple(t.shape)).encode()).hexdigest()[:16]


def _state_digest(state: State) -> str:
    names = ("pos", "ori", "held", "objects", "pot_onions", "pot_tick", "timestep")
    return _digest(torch.cat([getattr(state, n).reshape(state.batch_size, -1).long() for n in names], 1))


@pytest.fixture
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# ---------------------------------------------------------------------------------------------- pins

PINNED_SCRIPTED = {"coordination_ring": "20b7140053156a8c", "forced_coordination": "70affc7f0f583516"}


@pytest.mark.parametrize("name", sorted(PINNED_SCRIPTED))
def test_scripted_joint_actions_are_pinned(name: str) -> None:
    """4 games x 300 steps at epsilon 0.05: the moved and split planner picks the same joint actions."""
    layout = load_layout(name)
    pair, state = ScriptedPair(layout, epsilon=0.05, seed=0), initial_state(layout, 4)
    actions = []
    for _ in range(300):
        actions.append(pair.act(state))
        state, _, _ = step(layout, state, actions[-1])
    assert _digest(torch.stack(actions)) == PINNED_SCRIPTED[name]


def test_evaluation_is_pinned(one_thread) -> None:
    s0, _ = load_agent("coordination_ring/sp-s0")
    s1, _ = load_agent("coordination_ring/sp-s1")
    assert evaluate(s0, RING, games=8, steps=200, seed=0).scores == [80, 60, 60, 80, 80, 80, 60, 80]
    assert evaluate(s0, RING, games=8, steps=200, seed=0, partner=s1).scores == [0, 0, 0, 0, 0, 0, 20, 0]
    scripted = evaluate(ScriptedPair(RING, epsilon=0.05, seed=2), RING, games=4, steps=150, seed=0, max_batch=3)
    assert scripted.scores == [100, 100, 80, 100]
    cross = load_layout("cross")
    recorded = evaluate(load_agent("cross/sp-s0")[0], cross, games=3, steps=60, seed=1, record=True, max_batch=2)
    assert recorded.scores == [0, 0, 0] and len(recorded.recorded.states) == 61
    assert _state_digest(State.cat(recorded.recorded.states)) == "93e865c59746d42e"


def test_trajectories_and_imitation_data_are_pinned(one_thread) -> None:
    trajectories = collect_trajectories(load_agent("coordination_ring/sp-s0")[0], RING, games=3, steps=150, seed=3)
    assert trajectories.scores == [40, 40, 40]
    assert [_digest(trajectories.obs), _digest(trajectories.greedy_actions), _state_digest(trajectories.states)] == [
        "a2dd38f9fea38e52", "146df9bfb4e566b7", "24aab87192d7b531"]
    observations, actions = scripted_dataset(load_layout("cramped_room"), games=4, steps=120, epsilon=0.05, seed=1)
    assert [_digest(observations), _digest(actions)] == ["23e6c03039d33e54", "690485a5043e1e8c"]


PINNED_PPO = {
    # losses/policy, losses/value, losses/entropy, losses/approx_kl of every update; sum |w| and sum w of the weights;
    # digest of the games in progress after the last update.
    "sp": (
        [(-0.0011792841370334983, 5.192524739072724e-07, 1.7846548706293106, 0.00012869514472413357),
         (-0.0002860674214206771, 0.18911555595695972, 1.783138282597065, 2.207569795231734e-05)],
        (1724.2281957139958, 8.527215513612646), "9a87201bc38b3897",
    ),
    "fcp": (
        [(-0.002335284493055756, 8.538834457283428e-07, 1.7873201593756676, 0.0002197616542787273),
         (9.522461694816409e-05, 0.18671242776326835, 1.7891612872481346, 4.446260635404542e-05),
         (-0.0006931076988170304, 0.00015056392112455796, 1.78900708258152, 1.6413182166719054e-05)],
        (1725.568589791461, 8.586721566096458), "0abdf784b635bb1f",
    ),
}


@pytest.mark.parametrize("run", sorted(PINNED_PPO))
def test_ppo_updates_are_pinned(run: str, one_thread) -> None:
    """Self-play (2 updates of 4 games x 50 steps) and an FCP-style run with partner slots and episode ends."""
    from core.training.fcp import PartnerPool, learner_masks

    torch.manual_seed(0)
    model = ActorCritic(NetworkConfig(RING.height, RING.width))
    extra = {}
    if run == "sp":
        config = PPOConfig(num_envs=4, rollout_steps=50, seed=0, total_steps=400)
    else:
        config = PPOConfig(num_envs=4, rollout_steps=50, seed=0, total_steps=600, horizon=100)
        partners = [load_agent(a)[0] for a in ("coordination_ring/sp-s0", "coordination_ring/sp-s1-mid")]
        pool = PartnerPool(partners, device=torch.device("cpu"), generator=torch.Generator().manual_seed(7))

        def setup(n: int, rng: torch.Generator) -> torch.Tensor:
            pool.assign(n)
            return learner_masks(n, rng, 0.3)

        extra = {"learner_mask_fn": setup, "partner_act": pool.act}
    trainer = PPOTrainer(RING, model, config, **extra)
    history = trainer.train()
    losses, weights, games = PINNED_PPO[run]
    keys = ("losses/policy", "losses/value", "losses/entropy", "losses/approx_kl")
    assert [tuple(record[k] for k in keys) for record in history] == [pytest.approx(row, rel=1e-6) for row in losses]
    tensors = trainer.model.state_dict().values()
    sums = (float(sum(p.double().abs().sum() for p in tensors)), float(sum(p.double().sum() for p in tensors)))
    assert sums == pytest.approx(weights, rel=1e-6)
    assert _state_digest(trainer.games) == games


# ---------------------------------------------------------------------------------------------- the protocol


class _Always:
    """A foreign logits policy (not an ActorCritic, as an imported agent would be): always picks ``action``."""

    observes = True

    def __init__(self, action: int) -> None:
        self.action = int(action)

    def check(self, layout) -> None:
        """Plays any layout."""

    def to(self, device) -> _Always:
        return self

    def reset(self) -> None:
        """Remembers nothing."""

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        logits = torch.full((obs.shape[0], NUM_ACTIONS), -50.0)
        logits[:, self.action] = 50.0
        return logits

    def act(self, state: State, obs: torch.Tensor | None, sample) -> torch.Tensor:
        return act_from_logits(self, obs, sample)


def test_every_player_is_a_policy_and_only_networks_give_logits() -> None:
    network = ActorCritic(NetworkConfig(RING.height, RING.width))
    pair = CrossPlay(network, _Always(Action.STAY), torch.tensor([True, False]))
    players = [network, _Always(Action.STAY), ScriptedPair(RING), RandomPolicy(0), pair]
    assert all(isinstance(p, Policy) for p in players)
    assert [isinstance(p, LogitsPolicy) for p in players] == [True, True, False, False, True]
    assert [p.observes for p in players] == [True, True, False, False, True]


def test_the_random_policy_is_seeded_and_uniform() -> None:
    state = initial_state(RING, 300)
    first, again, other = (RandomPolicy(seed).act(state) for seed in (3, 3, 4))
    assert torch.equal(first, again) and not torch.equal(first, other)
    assert first.shape == (300, 2) and first.dtype == torch.long
    counts = torch.bincount(first.flatten(), minlength=NUM_ACTIONS)
    assert counts.sum() == 600 and bool((counts > 60).all()), counts  # 100 expected per action


def test_rollout_steps_like_step_and_hands_the_hook_the_state_before_each_step() -> None:
    start = initial_state(RING, 3)
    seen: list[tuple[int, State, torch.Tensor | None, torch.Tensor]] = []
    final = rollout(RING, RandomPolicy(5), start, steps=6,
                    hook=lambda t, s, obs, a, sparse, shaped: seen.append((t, s, obs, a)))
    replay, state = RandomPolicy(5), start
    for t, before, obs, actions in seen:
        assert before.equal(state) and obs is None  # the random policy reads no observations
        assert torch.equal(actions, replay.act(state))
        state, _, _ = step(RING, state, actions)
    assert [t for t, *_ in seen] == list(range(6)) and final.equal(state)


def test_rollout_encodes_only_when_asked_or_needed() -> None:
    observed: list[torch.Tensor] = []
    start = initial_state(RING, 2)
    rollout(RING, ScriptedPair(RING), start, steps=2, horizon=50, observe=True,
            hook=lambda t, s, obs, a, sparse, shaped: observed.append((obs.clone(), encode(RING, s, horizon=50))))
    assert len(observed) == 2 and all(torch.equal(a, b) for a, b in observed)
    with pytest.raises(ValueError, match="pass sample="):
        rollout(RING, _Always(Action.STAY), start, steps=1)


def test_evaluate_plays_exactly_the_policys_actions() -> None:
    """No special case: a policy evaluate has never heard of plays its own joint actions, step by step."""
    played = evaluate(RandomPolicy(9), RING, games=1, steps=20, seed=0, record=True).recorded.states
    replay, state = RandomPolicy(9), initial_state(RING)
    for recorded in played:
        assert recorded.equal(state)
        state, _, _ = step(RING, state, replay.act(state))


def test_cross_play_joins_both_policies_logits() -> None:
    pair = CrossPlay(_Always(Action.STAY), _Always(Action.INTERACT), torch.tensor([True, False, False, True]))
    actions = pair.act(initial_state(RING, 2), encode(RING, initial_state(RING, 2), horizon=10),
                       ActionSampler(greedy=True, generator=torch.Generator()))
    assert actions.tolist() == [[Action.STAY, Action.INTERACT], [Action.INTERACT, Action.STAY]]


def test_evaluate_refuses_what_a_policy_cannot_do() -> None:
    scripted, network = ScriptedPair(RING), _Always(Action.STAY)
    seen = []  # a black box's observer sees the observations and no logits (the attack's frequency filter)
    evaluate(scripted, RING, games=1, steps=2, observer=lambda *a: seen.append((a[3].shape, a[4])))
    assert seen == [((1, 2, 26, RING.height, RING.width), None)] * 2
    with pytest.raises(ValueError, match=r"the partner \(ScriptedPair\) has none"):
        evaluate(network, RING, games=1, steps=1, partner=scripted)
    with pytest.raises(ValueError, match="the scripted pair plays 'coordination_ring', not 'cross'"):
        evaluate(scripted, load_layout("cross"), games=1, steps=1)
