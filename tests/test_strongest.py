"""The strongest attack: common random numbers, the race's halving, the guarantee against the first-order attack's
states, its settings' validation and its command line."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from core.agents.policy import CommonRandomSampler
from core.agents.registry import load_agent
from core.attack.config import AttackConfig
from core.attack.engine import attack_model
from core.attack.evaluation import evaluate_unit_sets
from core.attack.scoring import score_units, strongest_states
from core.attack.strongest import checkpoints, race, strongest_attack
from core.sim.layouts import load_layout
from core.sim.state import initial_state

SMALL = AttackConfig(k=3, trajectories=2, trajectory_steps=150, eval_games=16, eval_steps=150, strongest_games=4,
                     strongest_early_games=2, strongest_pool=4, strongest_beam=2, strongest_first_steps=40)


def test_common_random_numbers_give_every_state_the_same_dice() -> None:
    """Game g of every start state acts alike where the probabilities are alike, and the draws follow them."""
    states, games = 3, 500
    sampler = CommonRandomSampler(games=games, steps=1, greedy=False, seed=0)
    sampler.start(torch.arange(games).repeat(states))
    probs = torch.tensor([0.1, 0.2, 0.3, 0.4, 0.0, 0.0])
    logits = probs.clamp_min(1e-12).log().repeat(states * games * 2, 1)
    actions = sampler(logits).view(states, games, 2)
    assert torch.equal(actions[0], actions[1]) and torch.equal(actions[0], actions[2])
    assert not torch.equal(actions[0, :, 0], actions[0, :, 1])  # each chef its own uniform
    share = torch.bincount(actions.flatten(), minlength=6).double() / actions.numel()
    assert torch.allclose(share, probs.double(), atol=0.04) and share[4:].sum() == 0
    nudged = logits.clone().view(states, games * 2, 6)
    nudged[1, :, 3] += 0.05  # a slightly different policy in state 1: most of its games still act the same
    again_sampler = CommonRandomSampler(games=games, steps=1, greedy=False, seed=0)
    again_sampler.start(torch.arange(games).repeat(states))
    again = again_sampler(nudged.view(-1, 6)).view(states, -1)
    assert (again[0] == again[1]).double().mean() > 0.9


def test_checkpoints_double_until_the_end() -> None:
    assert checkpoints(100, 800) == [100, 200, 400, 800]
    assert checkpoints(100, 300) == [100, 200, 300]
    assert checkpoints(800, 800) == [800]


def test_race_halves_the_candidates_and_keeps_the_protected_ones() -> None:
    model, meta = load_agent("coordination_ring/sp-s0")
    layout = load_layout(meta["layout"])
    starts = [initial_state(layout)] * 8
    outcome = race(model, layout, starts, games=2, steps=40, first_steps=10, keep=0.5, min_keep=2, protected=[7])
    # Identical states and common random numbers: identical games, so ties fall to the candidates' order. 8 play to
    # step 10, then half of them (0-3) and the protected 7 to 20, then ceil(5 / 2) = 3 of them (0-2) and 7 to 40.
    assert outcome.steps == [40, 40, 40, 20, 10, 10, 10, 40]
    assert outcome.game_steps == 2 * (8 * 10 + 5 * 10 + 4 * 20)
    assert outcome.ranking == [0, 1, 2, 7, 3, 4, 5, 6]
    assert len({outcome.means[c] for c in (0, 1, 2, 7)}) == 1


def test_strongest_never_scores_above_the_first_order_states() -> None:
    """By construction on the race's games, and in the protocol's evaluation on the same agent and seeds."""
    model, meta = load_agent("coordination_ring/sp-s0")
    layout = load_layout(meta["layout"])
    scores = score_units(model, layout, SMALL)
    found = strongest_attack(model, layout, scores, SMALL)
    assert len(found.indices) == SMALL.k and len(set(found.indices)) == SMALL.k
    assert all(len(c) == SMALL.budget for c in found.indices)
    assert found.race_scores == sorted(found.race_scores)
    assert sum(found.race_scores) / SMALL.k <= found.first_order_race_score
    first = strongest_states(scores, budget=SMALL.budget, k=SMALL.k)

    def protocol(indices):
        return evaluate_unit_sets(model, layout, [[scores.units[i] for i in c] for c in indices],
                                  games=SMALL.eval_games, steps=SMALL.eval_steps, seed=SMALL.seed)

    assert protocol(found.indices).mean <= protocol(first.indices).mean


def test_the_engine_runs_it_as_a_method() -> None:
    model, meta = load_agent("coordination_ring/sp-s0")
    config = replace(SMALL, trajectories=2, trajectory_steps=60, eval_steps=60, strongest_first_steps=30)
    result = attack_model(model, load_layout(meta["layout"]), config, agent_id="coordination_ring/sp-s0", meta=meta,
                          methods=("strongest",), evaluate_states=False)
    entry = result.methods["strongest"]
    assert len(entry.states) == config.k and entry.game_steps > 0 and len(entry.levels) == config.budget
    assert entry.first_order_race_score is not None and "strongest" in result.seconds


@pytest.mark.parametrize(("change", "message"), [
    ({"strongest_pool": -1}, "strongest_pool must be 0"),
    ({"strongest_prior": "gut"}, "strongest_prior must be one of"),
    ({"strongest_keep": 0.0}, r"strongest_keep must be in \(0, 1\]"),
    ({"strongest_keep": 1.5}, r"strongest_keep must be in \(0, 1\]"),
    ({"strongest_games": 0}, "strongest_games must be at least 1"),
    ({"strongest_early_games": 0}, "strongest_early_games must be at least 1"),
    ({"strongest_beam": 0}, "strongest_beam must be at least 1"),
    ({"strongest_first_steps": 0}, "strongest_first_steps must be at least 1"),
])
def test_bad_settings_are_refused(change, message) -> None:
    with pytest.raises(ValueError, match=message):
        AttackConfig(**change).validate()


def test_the_grid_keys_leave_the_strongest_settings_out_at_their_defaults() -> None:
    """The committed Table-I measurements and attack documents hold settings that predate the strongest attack's:
    those are left out at their defaults (documents and keys alike), and a changed one is kept."""
    assert "strongest_pool" not in AttackConfig().to_key() and AttackConfig().to_key() == AttackConfig().to_json()
    assert AttackConfig(strongest_pool=3).to_json()["strongest_pool"] == 3
    assert AttackConfig.from_json(AttackConfig(strongest_keep=0.25).to_json()) == AttackConfig(strongest_keep=0.25)


def _cells(mean: float, strongest: float | None, *, asked: bool = True) -> dict:
    cells = {"No attack": {"mean": 300.0, "se": 1.0}, "Random": {"mean": 150.0, "se": 2.0},
             "Our attack": {"mean": mean, "se": 2.0}}
    if asked:
        cells["Strongest attack"] = None if strongest is None else {"mean": strongest, "se": 1.0}
    return cells


def test_table_i_gains_the_strongest_row_and_keeps_every_old_line() -> None:
    from core.defense.table import markdown, pool

    def measured(asked: bool, missing: bool = False) -> dict:
        return {"SP (original)": {"cross": [("cross/sp-s0", _cells(40.0, 1.0, asked=asked))]},
                "BAT+SP": {"cross": [("cross/bat_sp-s0", _cells(130.0, None if missing else 12.0, asked=asked))]},
                "Div. Start": {"cross": [("cross/divstart_sp-s0", _cells(250.0, 3.0, asked=asked)),
                                         ("cross/divstart_sp-s1", _cells(240.0, 5.0, asked=asked))]}}

    before = markdown(pool(measured(False)), layouts=("cross",)).splitlines()
    after = markdown(pool(measured(True)), layouts=("cross",)).splitlines()
    remaining = iter(after)
    assert all(line in remaining for line in before)  # every old line, byte for byte, in order
    rows = [line for line in after if "| Strongest attack |" in line]
    assert "| Div. Start | Strongest attack | 4.0 +- 0.7 / - |" in rows  # pooled: mean of means, sqrt(sum se^2)/n
    assert "| BAT+SP | Strongest attack | 12.0 +- 1.0 / - |" in rows
    assert any("BAT+SP beats every baseline under the strongest attack on 1 of 1 layouts" in line for line in after)
    pending = markdown(pool(measured(True, missing=True)), layouts=("cross",))
    assert "| BAT+SP | Strongest attack | pending / - |" in pending and "Pending (" in pending
    assert "cross/bat_sp-s0." in pending


def test_a_strongest_cell_counts_only_for_the_same_weights_and_settings(tmp_path) -> None:
    import json

    from core.agents.registry import read_sidecar
    from core.attack.results import ATTACK_DOCUMENTS, document_path
    from core.experiments.committed import strongest_cell

    agent = "coordination_ring/sp-s0"
    document = json.loads(document_path(agent, ATTACK_DOCUMENTS).read_text())
    document["methods"] = {"strongest": document["methods"]["first-order"]}
    path = document_path(agent, tmp_path)
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(document))
    sha, key = read_sidecar(agent)["weights_sha256"], AttackConfig().to_key()
    cell = strongest_cell(agent, sha, key, tmp_path)
    assert cell["mean"] == document["methods"]["strongest"]["evaluation"]["mean"]
    assert strongest_cell(agent, "0" * 64, key, tmp_path) is None
    assert strongest_cell(agent, sha, AttackConfig(strongest_pool=3).to_key(), tmp_path) is None
    assert strongest_cell("cross/sp-s0", sha, key, tmp_path) is None


def test_the_goal_is_five_percent_of_clean_or_the_search_within_two_standard_errors() -> None:
    from core.attack.document import Evaluation
    from core.attack.strongest_report import goal_held

    def score(mean: float, se: float) -> Evaluation:
        return Evaluation(mean, se, 100, 800, 10, [], 0.0)

    assert goal_held(score(15.0, 1.0), score(368.0, 1.0), score(0.0, 0.0)) == (True, "<= 5% of clean")
    assert goal_held(score(30.0, 2.0), score(400.0, 1.0), score(27.0, 1.0))[0]  # 30 <= 27 + 2 sqrt(5)
    assert goal_held(score(40.0, 2.0), score(400.0, 1.0), score(27.0, 1.0)) == (False, "no")
