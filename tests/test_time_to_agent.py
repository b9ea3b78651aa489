"""Named self-play recipes, the pieces the fast one adds to PPO (reward scale, the sparse first convolution in the
update), and a tiny ``time-to-agent`` run that beats a random policy."""

from __future__ import annotations

from dataclasses import asdict

import pytest
import torch

from core.agents.network import ActorCritic, NetworkConfig
from core.errors import Refused
from core.eval import evaluate
from core.sim.layout import Layout
from core.sim.layouts import load_layout, save_user_layout
from core.training.config import RECIPES, PPOConfig, recipe_config
from core.training.ppo import PPOTrainer
from core.training.time_to_agent import bench_time_to_agent, first_past, format_time_to_agent

# Each chef in a cell of its own with an onion dispenser, a pot, a dish dispenser and the serving window around it:
# no walking, so a soup takes a few dozen well-chosen actions and a random policy rarely finishes one.
STATIONS = ("XPXXXPX", "O1SXO2S", "XDXXXDX")


def test_recipes_are_ppo_settings_over_the_defaults() -> None:
    assert recipe_config("shipped") == PPOConfig()
    fast = recipe_config("fast")
    assert {name: getattr(fast, name) for name in RECIPES["fast"]} == RECIPES["fast"]
    assert recipe_config("fast", learning_rate=0.002, seed=3).learning_rate == 0.002  # settings win over the recipe
    with pytest.raises(Refused, match="unknown recipe 'quick'; known: shipped, fast"):
        recipe_config("quick")
    with pytest.raises(Refused, match="unknown PPO settings"):
        recipe_config("fast", learning_rat=0.1)
    with pytest.raises(Refused, match="reward_scale must be positive"):
        recipe_config("fast", reward_scale=0.0)


def test_train_sp_takes_a_recipe_and_the_options_given_over_it(monkeypatch) -> None:
    from typer.testing import CliRunner

    from app.cli import app

    seen = []
    monkeypatch.setattr("core.training.selfplay.train_selfplay", lambda *a, config, **k: seen.append(config))
    runner = CliRunner()
    assert runner.invoke(app, ["train", "sp", "--recipe", "fast", "--lr", "0.002", "--seed", "4"]).exit_code == 0
    assert asdict(seen[-1]) == asdict(recipe_config("fast", learning_rate=0.002, seed=4))
    assert runner.invoke(app, ["train", "sp"]).exit_code == 0 and seen[-1] == PPOConfig()
    result = runner.invoke(app, ["train", "sp", "--recipe", "quick"])
    assert result.exit_code == 2 and "unknown recipe 'quick'" in result.output


def test_the_sparse_first_convolution_in_the_update_takes_the_same_step() -> None:
    """PPOConfig.sparse_conv1 changes how the update's first convolution is computed, not what it computes."""
    stations = Layout.from_grid(STATIONS, name="stations")
    weights = []
    for sparse in (False, True):
        torch.manual_seed(0)
        model = ActorCritic(NetworkConfig(stations.height, stations.width))
        config = PPOConfig(num_envs=8, horizon=50, rollout_steps=50, minibatches=2, epochs=1, sparse_conv1=sparse)
        trainer = PPOTrainer(stations, model, config)
        before = model.conv1.weight.detach().clone()
        trainer.learn(trainer.collect())
        assert not torch.equal(before, model.conv1.weight)  # the update reached the first convolution
        weights.append({name: p.detach().clone() for name, p in model.named_parameters()})
    for name in weights[0]:
        assert torch.allclose(weights[0][name], weights[1][name], atol=1e-5, rtol=1e-4), name


def test_reward_scale_scales_the_training_rewards_and_nothing_else() -> None:
    stations = Layout.from_grid(STATIONS, name="stations")
    rollouts = []
    for scale in (1.0, 0.25):
        torch.manual_seed(0)
        model = ActorCritic(NetworkConfig(stations.height, stations.width))
        config = PPOConfig(num_envs=16, horizon=50, rollout_steps=50, minibatches=2, reward_scale=scale)
        rollouts.append(PPOTrainer(stations, model, config).collect())
    plain, scaled = rollouts
    assert plain.rewards.abs().sum() > 0  # a random chef puts onions into its pot within 800 steps
    assert torch.equal(plain.actions, scaled.actions) and torch.equal(scaled.rewards, plain.rewards * 0.25)
    assert plain.episode_scores == scaled.episode_scores  # scores are the sparse team score, unscaled


def test_first_past_reads_the_curve() -> None:
    curve = [{"steps": 100, "seconds": 1.0, "score": None}, {"steps": 200, "seconds": 2.0, "score": 40.0},
             {"steps": 300, "seconds": 3.0, "score": 30.0}, {"steps": 400, "seconds": 4.0, "score": 60.0}]
    assert first_past(curve, 35) == {"threshold": 35, "steps": 200, "seconds": 2.0, "cpu_seconds": None}
    assert first_past(curve, 50)["steps"] == 400 and first_past(curve, 61) is None


@pytest.mark.slow
def test_a_tiny_time_to_agent_run_beats_a_random_policy() -> None:
    """The benchmark's smallest configuration: the fast recipe, shortened, on a station kitchen."""
    save_user_layout(Layout.from_grid(STATIONS, name="stations"), source={"made_by": "test"})
    stations = load_layout("stations")
    torch.manual_seed(0)
    random_score = evaluate(ActorCritic(NetworkConfig(stations.height, stations.width)), stations, games=32,
                            steps=400, seed=0)
    # 8 epochs per update and shaping that lasts the run: 40,000 steps learn a soup or more a game (70.6 +- 7.0
    # against random's 3.1 +- 1.3 here); with the fast recipe's 2 epochs or 20,000 steps it does not yet.
    settings = {"num_envs": 16, "horizon": 200, "rollout_steps": 50, "shaping_horizon": 200_000,
                "total_steps": 40_000, "minibatches": 4, "epochs": 8}
    report = bench_time_to_agent("stations", recipes=("fast",), max_seconds=None, thresholds=(10.0,), eval_games=32,
                                 eval_steps=400, settings=settings)
    run = report["runs"][0]
    assert run["steps"] == 40_000 and run["finished_recipe"] and report["target"]["protocol_score"] is None
    assert [p["steps"] for p in run["curve"]] == list(range(800, 40_001, 800))
    assert run["final"]["mean"] - 2 * run["final"]["se"] > random_score.mean + 2 * random_score.se
    assert run["first_past"][0] == first_past(run["curve"], 10.0)
    assert "fast: 40,000 steps" in format_time_to_agent(report)
    with pytest.raises(Refused, match="unknown recipe"):
        bench_time_to_agent("stations", recipes=("slow",))
