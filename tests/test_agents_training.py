"""The network, policy helpers, checkpoint I/O, GAE, the PPO loss and the evaluation protocol."""

from __future__ import annotations

import json
import math

import pytest
import torch

from core.agents.checkpoint import agent_paths, load_checkpoint, save_checkpoint
from core.agents.network import ActorCritic, NetworkConfig, greedy_actions, policy_probs
from core.eval import cross_play_rows, cross_play_table, evaluate, mean_and_se
from core.sim.constants import Action
from core.sim.encoding import encode
from core.sim.layouts import load_layout
from core.sim.state import initial_state
from core.training.ppo import PPOConfig, compute_gae, flush_subnormals, ppo_loss


def test_network_shapes_and_any_dtype_input() -> None:
    ring = load_layout("coordination_ring")
    model = ActorCritic(NetworkConfig(ring.height, ring.width))
    obs = encode(ring, initial_state(ring, 3), horizon=400).flatten(0, 1)
    logits, value = model(obs)
    assert logits.shape == (6, 6) and value.shape == (6,)
    logits_f, value_f = model(obs.float())
    assert torch.allclose(logits, logits_f) and torch.allclose(value, value_f)
    # Carroll et al. 2019: 3 convolutions of 25 filters, 3 dense layers of 64
    assert [m.out_channels for m in (model.conv1, model.conv2, model.conv3)] == [25, 25, 25]
    assert [layer.out_features for layer in model.dense] == [64, 64, 64]
    assert model.dense[0].in_features == 25 * (ring.height - 2) * (ring.width - 2)


@pytest.mark.parametrize(("height", "width"), [(5, 5), (7, 9), (5, 9), (3, 3), (4, 6)])
@pytest.mark.slow
def test_sparse_first_convolution_equals_the_convolution(height: int, width: int) -> None:
    torch.manual_seed(height * 10 + width)
    model = ActorCritic(NetworkConfig(height, width))
    counts = torch.randint(1, 20, (64, 26, height, width), dtype=torch.uint8)
    obs = (torch.rand(64, 26, height, width) < 0.05).to(torch.uint8) * counts
    obs[3] = 0  # an observation with no non-zero entry at all
    with torch.no_grad():
        sparse, dense = model(obs), model(obs.float())  # integer input takes the sparse product, float the Conv2d
    assert model._conv1_cache is not None
    for a, b in zip(sparse, dense):
        assert torch.allclose(a, b, atol=1e-5, rtol=1e-5)
    # The cached matrix follows the weights: after an optimizer step and after loading other weights.
    optimizer = torch.optim.SGD(model.parameters(), lr=0.5)
    model(obs)[0].square().sum().backward()  # with gradients: the Conv2d path
    optimizer.step()
    other = ActorCritic(NetworkConfig(height, width))
    for step in ("optimizer step", "load_state_dict"):
        if step == "load_state_dict":
            model.load_state_dict(other.state_dict())
        with torch.inference_mode():
            sparse = model(obs)[0]
        with torch.no_grad():
            dense = model(obs.float())[0]
        assert torch.allclose(sparse, dense, atol=1e-5, rtol=1e-5), step
    ring = load_layout("coordination_ring")
    ring_model = ActorCritic(NetworkConfig(ring.height, ring.width))
    encoded = encode(ring, initial_state(ring, 2), horizon=400).flatten(0, 1)
    with torch.no_grad():
        assert torch.allclose(ring_model(encoded)[0], ring_model(encoded.float())[0], atol=1e-5, rtol=1e-5)


def test_temperature_softmax_and_argmax() -> None:
    logits = torch.tensor([[0.0, math.log(2.0)]])
    assert torch.allclose(policy_probs(logits), torch.tensor([[1 / 3, 2 / 3]]))
    # T = 1.5: weights 1 and 2 ** (1 / 1.5)
    w = 2 ** (1 / 1.5)
    assert torch.allclose(policy_probs(logits, 1.5), torch.tensor([[1 / (1 + w), w / (1 + w)]]))
    assert policy_probs(logits, 10.0)[0, 1] < policy_probs(logits, 1.5)[0, 1] < policy_probs(logits)[0, 1]
    assert greedy_actions(torch.tensor([[0.1, 3.0, -1.0]])).tolist() == [1]
    with pytest.raises(ValueError, match="temperature must be positive"):
        policy_probs(logits, 0.0)


def _gae_by_definition(rewards, values, dones, last_value, gamma, lam):
    """A_t = sum_l (gamma lambda)^l delta_{t+l}, truncated at episode ends (an independent formulation)."""
    steps = len(rewards)
    nxt = values[1:] + [last_value]
    deltas = [rewards[t] + gamma * nxt[t] * (1 - dones[t]) - values[t] for t in range(steps)]
    out = []
    for t in range(steps):
        total, weight = 0.0, 1.0
        for k in range(t, steps):
            total += weight * deltas[k]
            if dones[k]:
                break
            weight *= gamma * lam
        out.append(total)
    return out


@pytest.mark.parametrize(("gamma", "lam"), [(0.99, 0.95), (0.9, 0.0), (1.0, 1.0), (0.5, 0.7)])
def test_gae_known_answers(gamma: float, lam: float) -> None:
    rewards = [1.0, 0.0, 2.0, -1.0, 0.5]
    values = [0.5, 0.2, 0.1, 0.0, 0.3]
    dones = [0.0, 0.0, 1.0, 0.0, 0.0]
    last = 0.7
    adv, ret = compute_gae(
        torch.tensor(rewards).unsqueeze(1), torch.tensor(values).unsqueeze(1), torch.tensor(dones).unsqueeze(1),
        torch.tensor([last]), gamma=gamma, gae_lambda=lam,
    )
    expected = _gae_by_definition(rewards, values, dones, last, gamma, lam)
    assert torch.allclose(adv.squeeze(1), torch.tensor(expected), atol=1e-6)
    assert torch.allclose(ret.squeeze(1), torch.tensor(expected) + torch.tensor(values), atol=1e-6)


def test_gae_literal_example() -> None:
    # gamma 0.5, lambda 1: deltas 1 + 0.5*2 - 0 = 2 and 3 - 2 = 1 (episode ends); A_0 = 2 + 0.5 * 1 = 2.5
    adv, _ = compute_gae(torch.tensor([[1.0], [3.0]]), torch.tensor([[0.0], [2.0]]), torch.tensor([[0.0], [1.0]]),
                         torch.tensor([9.0]), gamma=0.5, gae_lambda=1.0)
    assert adv.squeeze(1).tolist() == [2.5, 1.0]


def test_ppo_loss_on_a_hand_built_batch() -> None:
    logits = torch.zeros(4, 6, requires_grad=True)  # uniform policy
    actions = torch.tensor([0, 1, 2, 3])
    old_logprobs = torch.full((4,), -math.log(6))  # ratio 1
    advantages = torch.tensor([1.0, -1.0, 2.0, 0.0])
    values = torch.tensor([0.0, 1.0, 2.0, 3.0])
    returns = torch.tensor([1.0, 1.0, 0.0, 3.0])
    loss, stats = ppo_loss(logits, values, actions, old_logprobs, advantages, returns,
                           clip_coef=0.2, vf_coef=0.5, ent_coef=0.01)
    assert stats["losses/policy"] == pytest.approx(-0.5)  # -mean(advantages)
    assert stats["losses/value"] == pytest.approx(0.5 * (1 + 0 + 4 + 0) / 4)
    assert stats["losses/entropy"] == pytest.approx(math.log(6))
    assert loss.item() == pytest.approx(-0.5 + 0.5 * 0.625 - 0.01 * math.log(6))
    # A ratio above 1 + clip with a positive advantage is clipped: no gradient flows through it.
    big = torch.zeros(1, 6)
    big[0, 0] = 5.0
    big.requires_grad_(True)
    loss, _ = ppo_loss(big, torch.zeros(1), torch.tensor([0]), torch.tensor([-math.log(6)]), torch.tensor([1.0]),
                       torch.zeros(1), clip_coef=0.2, vf_coef=0.0, ent_coef=0.0)
    loss.backward()
    assert torch.count_nonzero(big.grad) == 0


def test_ppo_config_validation() -> None:
    with pytest.raises(ValueError, match="num_envs must be at least 1"):
        PPOConfig(num_envs=0).validate()
    with pytest.raises(ValueError, match="split evenly"):
        PPOConfig(num_envs=3, horizon=400, rollout_steps=100, minibatches=7).validate()
    with pytest.raises(ValueError, match="rollout_steps must divide the horizon 400"):
        PPOConfig(rollout_steps=150).validate()


def test_checkpoint_round_trip_and_refusals(tmp_path) -> None:
    ring = load_layout("coordination_ring")
    torch.manual_seed(0)
    model = ActorCritic(NetworkConfig(ring.height, ring.width))
    path = tmp_path / "coordination_ring" / "sp-s0.safetensors"
    save_checkpoint(path, model, {"layout": "coordination_ring", "algorithm": "sp", "seed": 0})
    loaded, meta = load_checkpoint(path)
    obs = encode(ring, initial_state(ring), horizon=400)[0]
    assert torch.equal(loaded(obs)[0], model(obs)[0])
    assert meta["layout"] == "coordination_ring" and meta["network"]["height"] == 5
    # tampered weights
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="does not match the SHA-256"):
        load_checkpoint(path)
    # a pickle (torch.save) is refused without being unpickled
    torch.save(model.state_dict(), path)
    sidecar = json.loads(path.with_suffix(".json").read_text())
    import hashlib

    sidecar["weights_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    path.with_suffix(".json").write_text(json.dumps(sidecar))
    with pytest.raises(ValueError, match="not a safetensors file"):
        load_checkpoint(path)
    path.with_suffix(".json").unlink()
    with pytest.raises(ValueError, match="no JSON sidecar"):
        load_checkpoint(path)


def test_agent_ids() -> None:
    weights, sidecar = agent_paths("cross/sp-s3")
    assert weights.name == "sp-s3.safetensors" and weights.parent.name == "cross" and sidecar.suffix == ".json"
    with pytest.raises(ValueError, match="agent id must look like"):
        agent_paths("cross/../../etc")


def test_mean_and_standard_error() -> None:
    mean, se = mean_and_se([0.0, 20.0, 40.0, 20.0])
    assert mean == 20.0
    assert se == pytest.approx(math.sqrt((400 + 0 + 400 + 0) / 3 / 4))
    assert mean_and_se([5.0]) == (5.0, 0.0)


def test_evaluation_is_deterministic_and_batched() -> None:
    ring = load_layout("coordination_ring")
    torch.manual_seed(1)
    model = ActorCritic(NetworkConfig(ring.height, ring.width))
    first = evaluate(model, ring, games=6, steps=50, seed=3)
    again = evaluate(model, ring, games=6, steps=50, seed=3, max_batch=4)
    assert first.scores == again.scores and len(first.scores) == 6
    other = evaluate(model, ring, games=6, steps=50, seed=3, start_states=[initial_state(ring)] * 2)
    assert other.states == 2 and len(other.per_state) == 2
    with pytest.raises(ValueError, match="built for a 5x5 grid"):
        evaluate(model, load_layout("cross"), games=1, steps=1)


def _constant_policy(layout, action: int) -> ActorCritic:
    """A policy that takes ``action`` with probability ~1 in every state."""
    model = ActorCritic(NetworkConfig(layout.height, layout.width))
    with torch.no_grad():
        model.logits_head.weight.zero_()
        model.logits_head.bias.fill_(-50.0)
        model.logits_head.bias[action] = 50.0
    return model


def test_cross_play_puts_the_agent_on_chef_0_of_even_games_and_chef_1_of_odd_games() -> None:
    assert cross_play_rows([0, 1, 2]).tolist() == [True, False, False, True, True, False]
    ring = load_layout("coordination_ring")
    start = initial_state(ring)
    moves = {}
    for action in (0, 1, 2, 3):  # a direction in which chef 0 can walk from the start
        mover, stayer = _constant_policy(ring, action), _constant_policy(ring, Action.STAY)
        played = evaluate(mover, ring, games=2, steps=3, seed=0, partner=stayer, record=True).recorded.states
        moves[action] = [(s.pos[0, 0].tolist(), s.pos[0, 1].tolist()) for s in played]
    chef0, chef1 = start.pos[0, 0].tolist(), start.pos[0, 1].tolist()
    assert all(path[-1][1] == chef1 for path in moves.values())  # the partner (stay) holds chef 1 in game 0
    assert any(path[-1][0] != chef0 for path in moves.values())  # and the agent moves chef 0
    stayer = _constant_policy(ring, Action.STAY)
    with pytest.raises(ValueError, match="observer"):
        evaluate(stayer, ring, games=1, steps=1, partner=stayer, observer=lambda *a: None)
    with pytest.raises(ValueError, match="partner: the network was built for a 5x5 grid"):
        evaluate(_constant_policy(load_layout("cross"), 4), load_layout("cross"), games=1, steps=1, partner=stayer)


def test_cross_play_with_itself_is_self_play_and_the_table_holds_every_pair() -> None:
    ring = load_layout("coordination_ring")
    torch.manual_seed(4)
    first, second = (ActorCritic(NetworkConfig(ring.height, ring.width)) for _ in range(2))
    alone = evaluate(first, ring, games=4, steps=40, seed=2)
    assert evaluate(first, ring, games=4, steps=40, seed=2, partner=first).scores == alone.scores
    table = cross_play_table({"a": first, "b": second}, ring, games=4, steps=40, seed=2)
    assert table["a"]["a"].scores == alone.scores and table["a"]["b"] is table["b"]["a"]
    assert table["a"]["b"].scores == evaluate(first, ring, games=4, steps=40, seed=2, partner=second).scores
    with pytest.raises(ValueError, match="no agents to pair"):
        cross_play_table({}, ring)


@pytest.mark.slow
def test_tiny_training_beats_a_random_policy_on_cramped_room() -> None:
    """Seconds of behaviour cloning on the scripted pair's games lift the evaluated score well above random."""
    from core.training.imitation import behaviour_clone, scripted_dataset

    cramped = load_layout("cramped_room")
    torch.manual_seed(0)
    model = ActorCritic(NetworkConfig(cramped.height, cramped.width))
    before = evaluate(model, cramped, games=32, steps=400, seed=5)
    observations, actions = scripted_dataset(cramped, games=16, steps=400, seed=0)
    losses = behaviour_clone(model, observations, actions, epochs=10, seed=0)
    after = evaluate(model, cramped, games=32, steps=400, seed=5)
    assert losses[-1] < 0.6 * losses[0]
    # At least one more soup per game on average, and clear of both standard errors.
    assert after.mean >= before.mean + 20.0
    assert after.mean - 3 * after.se > before.mean + 3 * before.se


def test_behaviour_cloning_refuses_bad_input() -> None:
    from core.training.imitation import behaviour_clone

    model = ActorCritic(NetworkConfig(4, 5))
    with pytest.raises(ValueError, match="as many actions as observations"):
        behaviour_clone(model, torch.zeros(3, 26, 4, 5), torch.zeros(2, dtype=torch.long))
    with pytest.raises(ValueError, match="epochs"):
        behaviour_clone(model, torch.zeros(2, 26, 4, 5), torch.zeros(2, dtype=torch.long), epochs=0)


def _tiny_trainer(run_dir, total_steps):
    from core.training.ppo import PPOTrainer

    cramped = load_layout("cramped_room")
    torch.manual_seed(0)
    model = ActorCritic(NetworkConfig(cramped.height, cramped.width))
    config = PPOConfig(total_steps=total_steps, num_envs=2, horizon=20, rollout_steps=10, epochs=2, minibatches=2,
                       checkpoint_every=1)
    return PPOTrainer(cramped, model, config, run_dir=run_dir)


def test_training_is_reproducible_and_resumes_exactly(tmp_path) -> None:
    straight = _tiny_trainer(tmp_path / "a", 60)
    straight.train()
    interrupted = _tiny_trainer(tmp_path / "b", 60)
    interrupted.train(should_stop=lambda: interrupted.update >= 1)
    assert interrupted.update == 1
    resumed = _tiny_trainer(tmp_path / "b", 60)
    assert resumed.load_state() and resumed.update == 1 and resumed.global_step == 20
    resumed.train()
    assert resumed.update == straight.update == 3
    for (name, a), (_, b) in zip(straight.model.state_dict().items(), resumed.model.state_dict().items()):
        assert torch.equal(a, b), name
    lines = (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["update"] for line in lines] == [1, 2, 3]
    assert {"charts/episode_score", "losses/value", "losses/entropy", "perf/steps_per_s"} <= set(json.loads(lines[0]))


def test_resume_drops_log_records_written_after_the_saved_state(tmp_path) -> None:
    interrupted = _tiny_trainer(tmp_path / "run", 80)
    interrupted.config.checkpoint_every = 2  # killed at update 3: the saved state is update 2's
    interrupted.train(should_stop=lambda: interrupted.update >= 3)
    log = tmp_path / "run" / "metrics.jsonl"
    assert [json.loads(line)["update"] for line in log.read_text().splitlines()] == [1, 2, 3]
    resumed = _tiny_trainer(tmp_path / "run", 80)
    assert resumed.load_state() and resumed.update == 2
    resumed.train()
    assert [json.loads(line)["update"] for line in log.read_text().splitlines()] == [1, 2, 3, 4]


def test_resume_refuses_a_changed_configuration(tmp_path) -> None:
    first = _tiny_trainer(tmp_path / "run", 40)
    first.train()
    changed = _tiny_trainer(tmp_path / "run", 40)
    changed.config.learning_rate = 0.5
    with pytest.raises(ValueError, match="configuration changed.*learning_rate"):
        changed.load_state()


def _scripted_trainer(run_dir, scores, *, guard=True, max_rollbacks=3):
    """A tiny run whose batches of finished episodes report ``scores`` (one per batch, every second update)."""
    from core.training.ppo import PPOTrainer

    class Scripted(PPOTrainer):
        def collect(self):
            rollout = super().collect()
            if rollout.episode_scores:
                rollout.episode_scores = [scores[self.update // 2]] * len(rollout.episode_scores)
            return rollout

    cramped = load_layout("cramped_room")
    torch.manual_seed(0)
    model = ActorCritic(NetworkConfig(cramped.height, cramped.width))
    config = PPOConfig(total_steps=20 * 2 * len(scores), num_envs=2, horizon=20, rollout_steps=10, epochs=1,
                       minibatches=2, checkpoint_every=1, collapse_guard=guard, collapse_max_rollbacks=max_rollbacks)
    weights: dict[int, dict[str, torch.Tensor]] = {}

    def keep(record):
        weights[record["update"]] = {k: v.clone() for k, v in trainer.model.state_dict().items()}

    trainer = Scripted(cramped, model, config, run_dir=run_dir, progress=keep)
    return trainer, weights


def _same_weights(a, b) -> bool:
    return all(torch.equal(a[name], b[name]) for name in a)


COLLAPSE = [50.0, 60.0, 60.0, 5.0, 5.0, 5.0, 40.0]  # healthy, then three batches below 0.2 x 60


def test_collapse_guard_is_inert_on_a_healthy_run(tmp_path) -> None:
    with_guard, _ = _scripted_trainer(tmp_path / "a", [50.0, 60.0, 30.0])
    without, _ = _scripted_trainer(tmp_path / "b", [50.0, 60.0, 30.0], guard=False)
    with_guard.train()
    without.train()
    assert _same_weights(with_guard.model.state_dict(), without.model.state_dict())
    assert with_guard.history[-1]["guard/rollbacks"] == 0 and "guard/rollbacks" not in without.history[-1]


@pytest.mark.slow
def test_collapse_guard_rolls_back_to_the_last_validated_weights(tmp_path) -> None:
    trainer, weights = _scripted_trainer(tmp_path / "run", COLLAPSE)
    trainer.train()
    rolled = [r for r in trainer.history if "guard/rolled_back_to_update" in r]
    # Batch 2 (update 6) was healthy, so the weights of update 4 that played it are the last validated ones; the
    # third collapsed batch in a row ends at update 12.
    assert [(r["update"], r["guard/rolled_back_to_update"]) for r in rolled] == [(12, 4)]
    assert _same_weights(weights[12], weights[4]) and not _same_weights(weights[11], weights[4])
    assert trainer.history[-1]["guard/rollbacks"] == 1
    # Without the guard the same run keeps the weights it collapsed with.
    unguarded, kept = _scripted_trainer(tmp_path / "off", COLLAPSE, guard=False)
    unguarded.train()
    assert not _same_weights(kept[12], kept[4])


def test_collapse_guard_stops_a_run_that_keeps_collapsing(tmp_path) -> None:
    from core.training.ppo import TrainingCollapsed

    trainer, _ = _scripted_trainer(tmp_path / "run", COLLAPSE, max_rollbacks=0)
    with pytest.raises(TrainingCollapsed, match="collapsed .* after 0 rollbacks at update 12"):
        trainer.train()


@pytest.mark.slow
def test_collapse_guard_state_survives_a_resume(tmp_path) -> None:
    straight, _ = _scripted_trainer(tmp_path / "a", COLLAPSE)
    straight.train()
    interrupted, _ = _scripted_trainer(tmp_path / "b", COLLAPSE)
    interrupted.train(should_stop=lambda: interrupted.update >= 9)
    resumed, _ = _scripted_trainer(tmp_path / "b", COLLAPSE)
    assert resumed.load_state() and resumed.guard["good_update"] == 4 and resumed.guard["low"] == 1
    resumed.train()
    assert _same_weights(straight.model.state_dict(), resumed.model.state_dict())
    assert [r.get("guard/rolled_back_to_update") for r in resumed.history if r["update"] == 12] == [4]


@pytest.mark.slow
def test_a_run_resumes_with_the_guard_switched_off_only_while_it_has_rolled_nothing_back(tmp_path) -> None:
    healthy = [50.0, 60.0, 30.0, 30.0]
    straight, _ = _scripted_trainer(tmp_path / "a", healthy, guard=False)
    straight.train()
    interrupted, _ = _scripted_trainer(tmp_path / "b", healthy)  # guarded, never triggered
    interrupted.train(should_stop=lambda: interrupted.update >= 3)
    resumed, _ = _scripted_trainer(tmp_path / "b", healthy, guard=False)
    assert resumed.load_state() and resumed.update == 3
    resumed.train()
    assert _same_weights(straight.model.state_dict(), resumed.model.state_dict())
    rolled, _ = _scripted_trainer(tmp_path / "c", COLLAPSE)  # rolls back at update 12
    rolled.train(should_stop=lambda: rolled.update >= 13)
    changed, _ = _scripted_trainer(tmp_path / "c", COLLAPSE, guard=False)
    with pytest.raises(ValueError, match="configuration changed .*collapse_guard"):
        changed.load_state()
    unguarded, _ = _scripted_trainer(tmp_path / "d", healthy, guard=False)
    unguarded.train(should_stop=lambda: unguarded.update >= 3)
    switched_on, _ = _scripted_trainer(tmp_path / "d", healthy)
    with pytest.raises(ValueError, match="configuration changed .*collapse_guard"):
        switched_on.load_state()


def _tiny_config(seed: int = 0) -> PPOConfig:
    return PPOConfig(total_steps=40, num_envs=2, horizon=20, rollout_steps=10, epochs=1, minibatches=2, seed=seed)


def test_selfplay_ships_agent_with_init_and_mid_partners(tmp_path) -> None:
    from core.agents.registry import load_agent
    from core.training.selfplay import train_selfplay

    weights = train_selfplay("cramped_room", _tiny_config(), run_dir=tmp_path / "run", out_dir=tmp_path,
                             eval_games=2, eval_steps=20)
    assert weights == tmp_path / "cramped_room" / "sp-s0.safetensors"
    _, meta = load_agent("cramped_room/sp-s0", root=tmp_path)
    assert meta["algorithm"] == "sp" and meta["steps"] == 40 and meta["evaluation"]["protocol"].startswith("2 games")
    _, init = load_agent("cramped_room/sp-s0-init", root=tmp_path)
    _, mid = load_agent("cramped_room/sp-s0-mid", root=tmp_path)
    assert init["steps"] == 0 and init["partner_level"] == "init" and mid["partner_level"] == "mid"


def test_choose_partner_snapshots_picks_half_the_final_score(tmp_path) -> None:
    from core.training.selfplay import choose_partner_snapshots

    cramped = load_layout("cramped_room")
    model = ActorCritic(NetworkConfig(cramped.height, cramped.width))
    for update, score in [(0, None), (5, 10.0), (10, 48.0), (15, 70.0), (20, 100.0)]:
        save_checkpoint(tmp_path / "snapshots" / f"update-{update:06d}.safetensors", model,
                        {"update": update, "steps": update * 100, "training_score": score})
    chosen = choose_partner_snapshots(tmp_path)
    assert [chosen[k].stem for k in ("init", "mid", "final")] == ["update-000000", "update-000010", "update-000020"]


def test_fcp_trains_against_a_pool_of_partner_levels(tmp_path) -> None:
    from core.agents.registry import load_agent
    from core.training.fcp import PartnerPool, train_fcp
    from core.training.selfplay import train_selfplay

    for seed in (0, 1):
        train_selfplay("cramped_room", _tiny_config(seed), run_dir=tmp_path / f"sp{seed}", out_dir=tmp_path,
                       eval_games=1, eval_steps=10)
    weights = train_fcp("cramped_room", ["cramped_room/sp-s0", "cramped_room/sp-s1"], _tiny_config(7),
                        run_dir=tmp_path / "fcp", out_dir=tmp_path, checkpoint_root=tmp_path, eval_games=2,
                        eval_steps=20)
    _, meta = load_agent("cramped_room/fcp-s7", root=tmp_path)
    assert weights.name == "fcp-s7.safetensors" and meta["algorithm"] == "fcp"
    # FCP keeps policy snapshots like SP: a run the collapse guard stops keeps the policies before its collapse
    kept = sorted(p.name for p in (tmp_path / "fcp" / "snapshots").glob("*.safetensors"))
    assert kept == [f"update-{u:06d}.safetensors" for u in range(_tiny_config().num_updates + 1)]
    assert meta["partners"] == [
        "cramped_room/sp-s0-init", "cramped_room/sp-s0-mid", "cramped_room/sp-s0",
        "cramped_room/sp-s1-init", "cramped_room/sp-s1-mid", "cramped_room/sp-s1",
    ]
    assert sorted(meta["cross_play"]) == ["cramped_room/sp-s0", "cramped_room/sp-s1"]  # with each final partner
    protocol = meta["cross_play"]["cramped_room/sp-s0"]["protocol"]
    assert protocol == "2 games x 20 steps, cross-play, sampled actions, seed 7"
    # The pool samples each game's partner and acts only through that partner's network.
    cramped = load_layout("cramped_room")
    silent, busy = ActorCritic(NetworkConfig(4, 5)), ActorCritic(NetworkConfig(4, 5))
    for model, favourite in ((silent, 4), (busy, 5)):
        for p in model.parameters():
            p.data.zero_()
        model.logits_head.bias.data[favourite] = 50.0
    pool = PartnerPool([silent, busy], device=torch.device("cpu"), generator=torch.Generator().manual_seed(0))
    pool.assign(8)
    obs = encode(cramped, initial_state(cramped, 8), horizon=400)[:, 0]
    actions = pool.act(obs, torch.arange(8), torch.zeros(8, dtype=torch.long))
    assert actions.tolist() == [4 if p == 0 else 5 for p in pool.partner_of_game.tolist()]
    with pytest.raises(ValueError, match="unknown agent 'cramped_room/sp-s9"):
        train_fcp("cramped_room", ["cramped_room/sp-s9"], _tiny_config(), run_dir=tmp_path / "x",
                  out_dir=tmp_path, checkpoint_root=tmp_path)
    with pytest.raises(ValueError, match="self_play_share"):
        train_fcp("cramped_room", ["cramped_room/sp-s0"], _tiny_config(), run_dir=tmp_path / "y",
                  out_dir=tmp_path, checkpoint_root=tmp_path, self_play_share=1.0)


def test_partner_pool_runs_every_partner_in_one_pass_with_each_partners_own_logits() -> None:
    from core.training.fcp import PartnerPool

    layout = load_layout("coordination_ring")
    torch.manual_seed(0)
    models = [ActorCritic(NetworkConfig(layout.height, layout.width)) for _ in range(5)]
    pool = PartnerPool(models, device=torch.device("cpu"), generator=torch.Generator().manual_seed(0))
    obs = encode(layout, initial_state(layout, 12), horizon=400).flatten(0, 1)  # 24 rows, both chefs
    obs = obs ^ (torch.rand(obs.shape, generator=torch.Generator().manual_seed(1)) < 0.1).to(obs.dtype)
    who = torch.tensor([0, 0, 0, 2, 2, 4] * 4)  # partners 1 and 3 have no rows, partner 0 the most
    with torch.inference_mode():
        separate = torch.stack([models[int(p)](obs[i:i + 1])[0][0] for i, p in enumerate(who)])
        torch.testing.assert_close(pool.logits(obs, who), separate, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="share a network configuration"):
        PartnerPool([models[0], ActorCritic(NetworkConfig(4, 5))], device=torch.device("cpu"),
                    generator=torch.Generator())


def test_fcp_learner_masks_one_side_per_game_or_both_in_the_self_play_share() -> None:
    from core.training.fcp import learner_masks

    pure = learner_masks(4000, torch.Generator().manual_seed(0))
    assert (pure.sum(1) == 1).all() and 0.45 < pure[:, 0].float().mean() < 0.55
    mixed = learner_masks(4000, torch.Generator().manual_seed(0), 0.25)
    both = mixed.all(1).float().mean()
    assert (mixed.sum(1) >= 1).all() and 0.22 < both < 0.28
    assert learner_masks(50, torch.Generator().manual_seed(0), 1.0).all()  # a share of 1: every game in self-play


def test_fcp_self_play_share_falls_linearly_over_its_horizon(tmp_path) -> None:
    from core.training.fcp import self_play_share_at, train_fcp

    share = [self_play_share_at(step, start=1.0, end=0.5, horizon=1000) for step in (0, 500, 1000, 5000)]
    assert share == [1.0, 0.75, 0.5, 0.5]
    assert self_play_share_at(0, start=1.0, end=0.25, horizon=0) == 0.25
    for options, message in (({"self_play_share_start": 1.5}, "self_play_share_start must be in"),
                             ({"self_play_share": 1.0}, "self_play_share must be in"),
                             ({"self_play_share_horizon": -1}, "self_play_share_horizon must be at least 0")):
        with pytest.raises(ValueError, match=message):
            train_fcp("cramped_room", ["cramped_room/sp-s0"], _tiny_config(), run_dir=tmp_path / "run",
                      checkpoint_root=tmp_path, out_dir=tmp_path, **options)
    assert not (tmp_path / "run").exists()


def _shipped_agents():
    from core.agents.registry import list_agents

    return [a for a in list_agents() if a.get("algorithm") in ("sp", "fcp")]


@pytest.mark.parametrize("agent", _shipped_agents(), ids=lambda a: a["id"])
@pytest.mark.slow
def test_every_shipped_agent_loads_and_plays(agent) -> None:
    """Each shipped checkpoint passes its SHA-256 check, fits its layout, and scores in a short evaluation."""
    from core.agents.registry import load_agent

    model, meta = load_agent(agent["id"])
    layout = load_layout(meta["layout"])
    assert meta["evaluation"]["protocol"].startswith("100 games x 800 steps")
    result = evaluate(model, layout, games=8, steps=200, seed=0)
    assert result.mean > 0, f"{agent['id']} delivered no soup in 8 games of 200 steps"


def test_flush_subnormals_is_scoped_to_its_block() -> None:
    tiny = torch.tensor([1e-39])  # a subnormal float32
    assert (tiny * 1.0).item() != 0
    with flush_subnormals():
        assert (tiny * 1.0).item() == 0
    assert (tiny * 1.0).item() != 0  # IEEE behaviour again for the rest of the process
    with flush_subnormals(enabled=False):
        assert (tiny * 1.0).item() != 0
