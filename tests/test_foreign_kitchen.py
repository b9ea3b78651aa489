"""An imported overcooked_ai kitchen works everywhere a built-in one does: play, train, evaluate, attack, defend,
the experiment grid's specs."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.attack.config import AttackConfig
from core.errors import Refused
from core.paths import user_agents_root
from core.sim.layouts import import_layout_file, layout_names, load_layout
from core.training.config import PPOConfig

REFERENCE = Path(__import__("overcooked").__file__).parent / "data" / "layouts"


def test_an_imported_kitchen_is_known_to_the_grid_and_the_planner():
    from core.agents.scripted import scripted_rollout
    from core.experiments.spec import parse_spec

    with pytest.raises(Refused, match="unknown layout 'five'"):
        parse_spec({"layouts": ["five"]})
    import_layout_file(REFERENCE / "five_by_five.layout", name="five", made_by="test")
    assert "five" in layout_names() and load_layout("five").rows[0] == "XDPXX"
    assert parse_spec({"layouts": ["five"]}).layouts == ("five",)
    report = scripted_rollout(load_layout("five"), steps=200)
    assert report["mean"] > 0


@pytest.mark.slow
def test_train_attack_and_defend_on_an_imported_kitchen(tmp_path):
    from core.agents.registry import load_agent
    from core.attack.engine import run_attack
    from core.defense.config import DefenseSpec, KickstartConfig
    from core.defense.jobs import run
    from core.eval import evaluate
    from core.training.selfplay import train_selfplay

    import_layout_file(REFERENCE / "five_by_five.layout", name="five", made_by="test")
    config = PPOConfig(total_steps=40, num_envs=2, horizon=20, rollout_steps=10, epochs=1, minibatches=2)
    train_selfplay("five", config, run_dir=tmp_path / "run", out_dir=user_agents_root(), eval_games=2, eval_steps=20)
    model, meta = load_agent("five/sp-s0")
    assert meta["layout"] == "five" and evaluate(model, load_layout("five"), games=2, steps=20).games == 2
    tiny = AttackConfig(trajectories=2, trajectory_steps=20, eval_games=2, eval_steps=20, k=2)
    result = run_attack("five/sp-s0", tiny)
    assert result.layout == "five" and result.units and all(u.j is not None for u in result.units)
    spec = DefenseSpec(
        method="bat", agent="five/sp-s0", steps=4 * 20 * 2, attack_states=2, random_states=1,
        kickstart=KickstartConfig(trajectories=4, trajectory_steps=40, epochs=2, batch_size=64),
        attack=AttackConfig(trajectories=2, trajectory_steps=40),
        ppo={"num_envs": 4, "rollout_steps": 20, "horizon": 40}, eval_games=2, eval_steps=20)
    assert run(spec, job_dir=tmp_path / "job") == "five/bat_sp-s0"
    assert load_agent("five/bat_sp-s0")[1]["parent"] == "five/sp-s0"


def test_a_game_on_an_imported_kitchen_exports_and_imports_as_an_overcooked_trajectory():
    from core.agents.policy import RandomPolicy
    from core.eval import evaluate
    from core.sim.layout import Layout
    from core.sim.trajectory_files import known_layout, trajectory_from_overcooked, trajectory_to_overcooked

    imported = import_layout_file(REFERENCE / "five_by_five.layout", name="five", made_by="test")
    recorded = evaluate(RandomPolicy(0), imported, games=1, steps=30, record=True).recorded
    data = trajectory_to_overcooked(imported, recorded.states, recorded.actions, recorded.rewards)
    layout, _states, _actions, rewards, _ = trajectory_from_overcooked(data)
    assert known_layout(layout).name == "five" and rewards == recorded.rewards
    stranger = Layout.from_grid(("XXPXX", "O1 2O", "X   X", "XDXSX"), name="stranger")
    with pytest.raises(Refused, match="import it first"):
        known_layout(stranger)
