"""The attack engine: J against finite differences, unit deltas, the frequency filter, combinations, baselines,
determinism, bad input, and (on a shipped agent) that the attack's top state hurts more than random states."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import pytest
import torch

from core.agents.network import ActorCritic, NetworkConfig
from core.attack.combine import random_combinations, strongest_combinations
from core.attack.document import AttackResult, Evaluation, MethodResult, Score
from core.attack.engine import METHODS, AttackConfig, run_attack, spearman, states_from_document
from core.attack.first_order import (
    distinct_samples,
    first_order_scores,
    probability_gradient,
    unit_deltas,
    unit_frequencies,
)
from core.attack.trajectories import Trajectories, collect_trajectories
from core.sim.constants import Obj
from core.sim.encoding import CHANNEL_NAMES, encode
from core.sim.layouts import load_layout
from core.sim.perturb import UnitPerturbation, apply_perturbations, enumerate_unit_perturbations
from core.sim.state import initial_state

SMALL = AttackConfig(trajectories=2, trajectory_steps=30, eval_games=2, eval_steps=20, ground_truth_games=2,
                     search_games=2, k=3, k_random=4)


def _channel(name: str) -> int:
    return CHANNEL_NAMES.index(name)


def test_first_order_score_matches_finite_differences() -> None:
    """J(u) = d/dh sum_t pi(a*_t | s_t - h delta(u)) at h = 0, checked by central differences in float64."""
    cramped = load_layout("cramped_room")
    torch.manual_seed(0)
    model = ActorCritic(NetworkConfig(cramped.height, cramped.width)).double()
    trajectories = collect_trajectories(model, cramped, games=2, steps=12, seed=1)
    units = enumerate_unit_perturbations(cramped)
    deltas = unit_deltas(cramped, initial_state(cramped), units, horizon=12)
    scores = first_order_scores(probability_gradient(model, trajectories), deltas)
    obs = trajectories.obs.flatten(0, 1).double()  # (T*N, 2, 26, H, W)
    actions = trajectories.greedy_actions.flatten(0, 1)

    def total_probability(shift: torch.Tensor) -> float:
        with torch.no_grad():
            logits, _ = model((obs + shift.unsqueeze(0)).flatten(0, 1))
            return float(torch.softmax(logits, -1).gather(1, actions.flatten().unsqueeze(1)).sum())

    h = 1e-6
    for i in range(len(units)):
        delta = deltas[i].double()
        numeric = (total_probability(-h * delta) - total_probability(h * delta)) / (2 * h)
        assert scores[i].item() == pytest.approx(numeric, rel=1e-4, abs=1e-7)
    assert scores.abs().max() > 0


def test_gradient_of_distinct_samples_equals_the_sum_over_every_recorded_step() -> None:
    """G takes one gradient per distinct (perspective, action, observation), weighted by its count: the same G as
    one gradient per recorded step, summed."""
    layout = load_layout("cramped_room")
    torch.manual_seed(0)
    model = ActorCritic(NetworkConfig(layout.height, layout.width)).double()
    trajectories = collect_trajectories(model, layout, games=3, steps=40, seed=2)
    obs = trajectories.obs.reshape(-1, 2, *trajectories.obs.shape[3:])
    actions = trajectories.greedy_actions.reshape(-1, 2)
    distinct, perspective, chosen, counts = distinct_samples(obs, actions)
    assert int(counts.sum()) == obs.shape[0] * 2 and distinct.shape[0] < obs.shape[0] * 2  # the start repeats
    for i in range(distinct.shape[0]):
        same = (obs[:, perspective[i]] == distinct[i]).flatten(1).all(1) & (actions[:, perspective[i]] == chosen[i])
        assert int(same.sum()) == int(counts[i])
    x = obs.flatten(0, 1).double().requires_grad_(True)
    probability = torch.softmax(model(x)[0], -1).gather(1, actions.flatten().unsqueeze(1)).sum()
    (every,) = torch.autograd.grad(probability, x)
    expected = every.view(-1, 2, *every.shape[1:]).sum(0)
    assert torch.allclose(probability_gradient(model, trajectories).double(), expected, rtol=1e-5, atol=1e-7)


def test_exact_objective_equals_the_probability_drop_on_perturbed_recorded_states() -> None:
    """J_exact(u) = sum over recorded observations of pi(a*|s_t) - pi(a*|s_t + delta(u)) where u's cell stays free."""
    from core.attack.first_order import exact_objective_scores

    cramped = load_layout("cramped_room")
    torch.manual_seed(0)
    model = ActorCritic(NetworkConfig(cramped.height, cramped.width)).double()  # float64: differences are small
    trajectories = collect_trajectories(model, cramped, games=3, steps=15, seed=2)
    units = [u for u in enumerate_unit_perturbations(cramped) if u.kind != "pot_onions"]
    never_used = (trajectories.objects == int(Obj.EMPTY)).all(0).all(0)
    units = [u for u in units if bool(never_used[cramped.cell_index(u.cell)])][:4]  # cells that stay empty
    assert units
    exact = exact_objective_scores(model, cramped, trajectories, units, horizon=15)
    deltas = unit_deltas(cramped, initial_state(cramped), units, horizon=15)
    obs = trajectories.obs.flatten(0, 1).double()
    actions = trajectories.greedy_actions.flatten()

    def total(shift: torch.Tensor) -> float:
        with torch.no_grad():
            logits, _ = model((obs + shift.unsqueeze(0)).flatten(0, 1))
            return float(torch.softmax(logits, -1).gather(1, actions.unsqueeze(1)).double().sum())

    for i in range(len(units)):
        expected = total(torch.zeros_like(deltas[i])) - total(deltas[i].double())
        assert exact[i].item() == pytest.approx(expected, rel=1e-9, abs=1e-12)
    assert exact.abs().max() > 0


def test_unit_deltas_equal_the_encoding_difference_for_every_kind() -> None:
    ring = load_layout("coordination_ring")
    base = initial_state(ring)
    units = enumerate_unit_perturbations(ring)
    assert {u.kind for u in units} == {"onion", "dish", "pot_onions"}
    deltas = unit_deltas(ring, base, units, horizon=800)
    clean = encode(ring, base, horizon=800, dtype=torch.float32)
    for unit, delta in zip(units, deltas, strict=True):
        perturbed = encode(ring, apply_perturbations(ring, base, [unit]), horizon=800, dtype=torch.float32)
        assert torch.equal(delta, (perturbed - clean)[0])
        changed = {CHANNEL_NAMES[c] for c in delta.abs().sum((0, 2, 3)).nonzero().flatten().tolist()}
        if unit.kind == "onion":
            assert changed == {"onions"}
        elif unit.kind == "dish":
            assert changed == {"dishes"}
        elif unit.count < 3:
            assert changed == {"onions_in_pot"}
            assert delta[0, _channel("onions_in_pot"), unit.y, unit.x] == unit.count
        else:  # a 3-onion pot is a soup that has just begun cooking
            assert changed == {"onions_in_soup", "soup_cook_time_remaining"}
            assert delta[1, _channel("soup_cook_time_remaining"), unit.y, unit.x] == 20
        assert delta.abs().sum() > 0 and torch.equal(delta[0], delta[1])


def _fake_trajectories(layout, objects: torch.Tensor, pots: torch.Tensor) -> Trajectories:
    steps, games = objects.shape[:2]
    states = initial_state(layout, steps * games)
    states.objects, states.pot_onions = objects.reshape(steps * games, -1), pots.reshape(steps * games, -1)
    return Trajectories(torch.zeros(steps, games, 2, 26, 1, 1, dtype=torch.uint8),
                        torch.zeros(steps, games, 2, dtype=torch.long), states, [0.0] * games, 0)


def test_frequency_filter_counts_the_units_object_at_its_cell() -> None:
    ring = load_layout("coordination_ring")
    onion = UnitPerturbation("onion", 1, 0)
    dish = UnitPerturbation("dish", 1, 0)
    pot2 = UnitPerturbation("pot_onions", 3, 0, 2)
    pot3 = UnitPerturbation("pot_onions", 3, 0, 3)
    steps, games, cells = 10, 2, ring.num_cells
    objects = torch.zeros(steps, games, cells, dtype=torch.int8)
    pots = torch.zeros(steps, games, cells, dtype=torch.int8)
    objects[:3, 0, ring.cell_index((1, 0))] = int(Obj.ONION)  # 3 of 20 recorded states
    pots[:, :, ring.cell_index((3, 0))] = 2  # always 2 onions, never 3
    freq = unit_frequencies(ring, _fake_trajectories(ring, objects, pots), [onion, dish, pot2, pot3])
    assert freq.tolist() == pytest.approx([0.15, 0.0, 1.0, 0.0])


def _brute_force(units, scores, candidates, budget, k):
    combos = []
    for c in itertools.combinations(sorted(candidates), budget):
        if len({units[i].cell for i in c}) == budget:
            combos.append((sum(float(scores[i]) for i in c), c))
    return sorted(combos, key=lambda e: -e[0])[:k]


def test_strongest_combinations_respect_cells_and_match_brute_force() -> None:
    ring = load_layout("coordination_ring")
    units = enumerate_unit_perturbations(ring)
    scores = torch.randn(len(units), generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    candidates = list(range(len(units)))[2:]
    expected = _brute_force(units, scores, candidates, 3, 10)
    for kwargs in ({}, {"max_enumerated": 0}):  # exact enumeration, then beam search
        chosen, how = strongest_combinations(units, scores, candidates, budget=3, k=10, **kwargs)
        assert how.startswith("enumeration" if not kwargs else "beam")
        assert len(chosen) == 10 == len(set(chosen))
        for members in chosen:
            assert len(members) == 3 and len({units[i].cell for i in members}) == 3
            assert set(members) <= set(candidates)
        totals = [sum(float(scores[i]) for i in c) for c in chosen]
        assert totals == sorted(totals, reverse=True)
        assert totals == pytest.approx([t for t, _ in expected])
    with pytest.raises(ValueError, match="budget and k"):
        strongest_combinations(units, scores, candidates, budget=0, k=1)


def test_random_combinations_are_feasible_distinct_and_seeded() -> None:
    ring = load_layout("coordination_ring")
    units = enumerate_unit_perturbations(ring)
    draw = lambda seed: random_combinations(units, range(len(units)), budget=3, k=40,
                                            generator=torch.Generator().manual_seed(seed))
    first = draw(0)
    assert first == draw(0) and first != draw(1)
    assert len(first) == 40 == len(set(first))
    base = initial_state(ring)
    for members in first:
        assert len({units[i].cell for i in members}) == 3
        apply_perturbations(ring, base, [units[i] for i in members])  # feasible: raises otherwise


def test_spearman_matches_scipy() -> None:
    stats = pytest.importorskip("scipy.stats")
    x = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0]
    y = [2.0, 7.0, 1.0, 8.0, 2.0, 8.0, 1.0, 8.0]
    assert spearman(x, y) == pytest.approx(stats.spearmanr(x, y).statistic)
    assert math.isnan(spearman([1.0, 1.0], [1.0, 2.0]))  # a constant side has no rank correlation


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k != "seconds"}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


J_KEYS = ("j", "summed_j")


def _split_j(value, found: list[float]):
    """``value`` without its J figures (units' ``j``, methods' ``summed_j``), which go to ``found`` in order."""
    if isinstance(value, dict):
        kept = {}
        for k, v in value.items():
            if k in J_KEYS:
                found.extend(v if isinstance(v, list) else [v])
            else:
                kept[k] = _split_j(v, found)
        return kept
    if isinstance(value, list):
        return [_split_j(v, found) for v in value]
    return value


def test_a_method_without_candidates_says_why_and_evaluates_nothing(monkeypatch) -> None:
    """An agent that leaves objects on every counter (clear_divider's RADIAL-PPO agent did): every unit's object is
    already at its cell in more than p_freq of its states, the filter drops them all, and the first-order attack has
    no state. The document says so instead of evaluating an empty set (which would be the clean start)."""
    from core.attack import scoring
    from core.attack.report import summary_lines

    monkeypatch.setattr(scoring, "unit_frequencies", lambda layout, trajectories, units: torch.ones(len(units)))
    document = run_attack("coordination_ring/sp-s0", SMALL, methods=["first-order", "random-f", "random"])
    units = len(document.units)
    assert all(u.filtered for u in document.units)
    for method in ("first-order", "random-f"):
        entry = document.methods[method]
        assert entry.states == [] and entry.evaluation is None
        assert entry.no_state == (f"the frequency filter dropped all {units} units: each one's object already "
                                  f"lies at its cell in more than p_freq = 0.05 of the agent's recorded states")
    assert document.methods["random"].no_state is None  # draws from every unit, filtered or not
    assert len(document.methods["random"].states) == SMALL.k_random
    assert f"  first-order  no state: the frequency filter dropped all {units} units" in "\n".join(
        summary_lines(document))


def test_attack_document_is_deterministic_and_round_trips(tmp_path) -> None:
    result = run_attack("coordination_ring/sp-s0", SMALL, methods=["first-order", "random", "random-f", "search"],
                        with_ground_truth=True)
    again = run_attack("coordination_ring/sp-s0", SMALL, methods=["first-order", "random", "random-f", "search"],
                       with_ground_truth=True)
    first = result.to_json()
    assert _without_timings(first) == _without_timings(again.to_json()) and first["version"] == 2
    written = json.loads(json.dumps(first))  # as attack.json holds it (tuples become lists)
    assert json.loads(json.dumps(AttackResult.from_json(written).to_json())) == written
    ring = load_layout("coordination_ring")
    for entry in first["methods"].values():
        for state in entry["states"]:
            assert len(state["units"]) == SMALL.budget
            assert len({(u["x"], u["y"]) for u in state["units"]}) == SMALL.budget
    kept = {(u["kind"], u["x"], u["y"], u["count"]) for u in first["units"] if not u["filtered"]}
    for name in ("first-order", "random-f"):
        for state in first["methods"][name]["states"]:
            assert {(u["kind"], u["x"], u["y"], u["count"]) for u in state["units"]} <= kept
    # First-order states are ranked by summed J, the strongest first.
    sums = first["methods"]["first-order"]["summed_j"]
    assert sums == sorted(sums, reverse=True)
    states = states_from_document(first, ring, "first-order")
    assert len(states) == SMALL.k
    rho = first["ground_truth"]["spearman_all"]
    assert rho is None or -1 <= rho <= 1  # None: every true drop equal (possible with 2 games)
    json.dumps(first, allow_nan=False)  # strict JSON
    with pytest.raises(ValueError, match="no method 'nope'"):
        states_from_document(first, ring, "nope")
    with pytest.raises(ValueError, match="is for layout"):
        states_from_document(first, load_layout("cross"))


def test_attack_refuses_bad_input() -> None:
    with pytest.raises(ValueError, match="budget must be at least 1"):
        run_attack("coordination_ring/sp-s0", AttackConfig(budget=0))
    with pytest.raises(ValueError, match="k must be at least 1"):
        run_attack("coordination_ring/sp-s0", AttackConfig(k=0))
    with pytest.raises(ValueError, match="unknown agent"):
        run_attack("nowhere/sp-s0", SMALL)
    with pytest.raises(ValueError, match="not the requested layout"):
        run_attack("coordination_ring/sp-s0", SMALL, layout_name="cross")
    with pytest.raises(ValueError, match="unknown attack method"):
        run_attack("coordination_ring/sp-s0", SMALL, methods=["magic"])
    ring = load_layout("coordination_ring")
    bad = initial_state(ring)
    bad.pos[0, 0] = 0  # a chef inside the counter at (0, 0)
    with pytest.raises(ValueError):
        run_attack("coordination_ring/sp-s0", SMALL, start_state=bad, evaluate_states=False)


@pytest.mark.slow
def test_top_first_order_state_hurts_more_than_random_states_on_a_shipped_agent() -> None:
    """On cross/sp-s0 the strongest first-order state lowers the score more than random 3-unit states do, by more
    than three combined standard errors (100 games each; measured with the evaluation protocol)."""
    document = run_attack("cross/sp-s0", AttackConfig(k=1, k_random=10, eval_games=100), methods=["first-order",
                                                                                                    "random"])
    ours, random = document.evaluation("first-order"), document.evaluation("random")
    assert ours.mean + 3 * (ours.se ** 2 + random.se ** 2) ** 0.5 < random.mean
    assert document.no_attack.mean > ours.mean


def test_attack_report_counts_each_paper_claim_per_agent() -> None:
    from core.attack.results import markdown_report

    paper_like = _scored("cross/sp-s0", 300, {"random": 200, "random-f": 150, "transfer": 100, "first-order": 50,
                                              "search": 20})
    # ours above Random; Random_F within two combined standard errors of Random (3 < 2 * sqrt(2^2 + 2^2))
    unlike = _scored("matrix/sp-s0", 300, {"random": 200, "random-f": 197, "first-order": 250},
                     se={"random": 2, "random-f": 2})
    text = markdown_report([unlike, paper_like])
    per_agent = text.split("## Per panel")[0]
    rows = {line.split(" | ")[0][2:]: line.split(" | ") for line in per_agent.splitlines() if line.startswith("| ")}
    assert rows["ours < Random"][2:] == ["1 of 2", "matrix/sp-s0 |"]
    assert rows["Random_F < Random"][2:] == ["1 of 2", "matrix/sp-s0 |"]
    assert rows["Random < No attack"][2:] == ["2 of 2", "- |"]
    assert rows["Transfer < Random"][2:] == ["1 of 1", "- |"]  # matrix/sp-s0 has no Transfer: not counted
    assert rows["search < ours"][2:] == ["1 of 1", "- |"]
    assert rows["cross/sp-s0"][-2] == "17%" and rows["matrix/sp-s0"][-2] == "83%"  # ours / no attack


def test_attack_report_pools_agents_per_panel_and_checks_claims_per_panel() -> None:
    from core.attack.results import markdown_report

    def document(agent: str, clean: float, ours: float, random: float, se: float = 1.0) -> AttackResult:
        return _scored(agent, clean, {"first-order": ours, "random": random},
                       se={None: se, "first-order": se, "random": se})

    # Two SP seeds on cross: one where ours loses to Random, one where it wins by more; pooled, ours wins.
    documents = [document("cross/sp-s0", 300, 180, 150, se=3), document("cross/sp-s1", 200, 10, 100, se=4),
                 document("cross/fcp-s0", 250, 240, 100)]
    per_panel = markdown_report(documents).split("## Per panel")[1]
    rows = {tuple(line.split(" | ")[:2]): line.split(" | ") for line in per_panel.splitlines() if line.startswith("| ")}
    sp = rows["| cross", "SP"]
    assert sp[2] == "2" and sp[3] == "250.0 +- 2.5 (200-300)"  # mean of means; sqrt(3^2 + 4^2) / 2; agent range
    assert sp[5] == "95.0 +- 2.5 (10-180)" and rows["| cross", "FCP"][3] == "250.0 +- 1.0"  # one agent: no range
    assert sp[6] == "399.5 / 36.1 / 5.0 |"  # the paper's Table I, Extra SP on cross
    claims = {line.split(" | ")[0][2:]: line.split(" | ") for line in per_panel.splitlines() if line.startswith("| ours")}
    assert claims["ours < Random"][2:] == ["1 of 2", "cross FCP |"]


def _scored(agent: str, clean: float, means: dict[str, float], se: dict[str | None, float] | None = None,
            ) -> AttackResult:
    """An attack document with only evaluations (s.e. 1 unless ``se`` says otherwise; None = the clean start)."""
    se = se or {}
    layout, name = agent.split("/")

    def evaluation(mean: float, method: str | None) -> Evaluation:
        return Evaluation(mean, se.get(method, 1.0), 4, 50, 1, [Score(mean, se.get(method, 1.0))], 0.0)

    return AttackResult(agent, layout, name.split("-")[0], None, AttackConfig(), {}, [], 0.0,
                        {m: MethodResult([], evaluation=evaluation(v, m)) for m, v in means.items()},
                        no_attack=evaluation(clean, None))


REPOSITORY = Path(__file__).resolve().parents[1]
COMMITTED = sorted(REPOSITORY.glob("docs/results/**/attack.json"))


def test_every_committed_attack_document_loads_and_round_trips() -> None:
    """The documents under docs/results/ load, and writing them back gives the same content (version-1
    documents, with no version field, gain only the version)."""
    assert any("laptop" in str(p) for p in COMMITTED) and len(COMMITTED) >= 24
    for path in COMMITTED:
        document = json.loads(path.read_text())
        result = AttackResult.from_json(document)
        assert result.version == document.get("version", 1), path
        assert result.to_json() == {**document, "version": 2}, path  # version 1 gains its number; 2 stays as it is
        assert result.layout == document["layout"] and set(result.methods) == set(document["methods"])


def test_attack_documents_refuse_what_they_cannot_read() -> None:
    document = json.loads(COMMITTED[0].read_text())
    for bad, message in [
        ({**document, "version": 3}, "version 3 is not one of"),
        ({k: v for k, v in document.items() if k != "units"}, "has no 'units'"),
        ({**document, "extra": 1}, r"unknown keys \['extra'\]"),
        ({**document, "methods": {"random": {"states": [], "colour": "red"}}}, r"method 'random' has unknown keys"),
        ({**document, "config": {**document["config"], "epsilon": 3}}, r"unknown attack settings \['epsilon'\]"),
        ([], "an attack document must be an object"),
    ]:
        with pytest.raises(ValueError, match=message):
            AttackResult.from_json(bad)


def test_methods_come_from_the_registry_in_their_order() -> None:
    from core.attack.methods import REGISTRY, register

    assert METHODS == tuple(REGISTRY) == ("first-order", "random", "random-f", "transfer", "search", "exact",
                                          "strongest")
    assert [m for m in METHODS if REGISTRY[m].exact_needed(AttackConfig())] == ["exact"]
    assert REGISTRY["strongest"].exact_needed(AttackConfig(strongest_prior="exact"))
    with pytest.raises(ValueError, match="registered twice"):
        register("random")(lambda context: None)


@pytest.mark.slow
def test_attack_document_equals_the_one_the_engine_made_before_its_split() -> None:
    """Every method's states, evaluations, J and the ground truth of cross/sp-s0 as the engine wrote them before the
    registry (tests/data/attack-cross-sp-s0-small.json, written by the old ``run_attack``), timings aside and J to
    1e-6 of its value."""
    reference = json.loads((REPOSITORY / "tests" / "data" / "attack-cross-sp-s0-small.json").read_text())
    config = AttackConfig(**reference["config"])
    result = run_attack("cross/sp-s0", config, methods=list(reference["methods"]), with_ground_truth=True)
    fresh = json.loads(json.dumps(result.to_json()))  # as attack.json holds it (tuples become lists)
    assert list(reference["methods"]) == [m for m in METHODS if m != "strongest"]  # made before it existed
    fresh_j, reference_j = [], []
    assert _split_j(_without_timings({k: v for k, v in fresh.items() if k != "version"}), fresh_j) == _split_j(
        _without_timings(reference), reference_j)  # states, evaluations, ground truth: exactly the same
    # J to 1e-6 of its value: since issue 26 the gradient sums each distinct sample once, weighted, in float64.
    assert fresh_j == pytest.approx(reference_j, rel=1e-6, abs=1e-9) and len(fresh_j) == len(reference_j) > 20
