"""The experiment grid: spec parsing and validation, task expansion and order, a tiny grid end to end on the local
backend, skip-if-done on rerun, and the same grid on Ray in local mode giving identical results."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from core.experiments.backends import LocalBackend, NoRunBackend
from core.experiments.report import write_report
from core.experiments.runner import run_grid
from core.experiments.spec import load_spec, parse_spec, shipped_specs
from core.experiments.store import ResultStore
from core.experiments.tasks import expand

TINY_PPO = {"num_envs": 4, "rollout_steps": 20, "horizon": 40, "checkpoint_every": 1}
TINY_ATTACK = {"trajectories": 2, "trajectory_steps": 20, "eval_games": 2, "eval_steps": 20, "ground_truth_games": 2,
               "k": 2, "k_random": 2}
TINY = {
    "name": "tiny", "layouts": ["cramped_room"], "algorithms": ["sp"], "seeds": [0, 1], "eval_games": 2,
    "eval_steps": 20,
    "train": {"sp_steps": 160, "ppo": TINY_PPO},
    "attack": {"methods": ["first-order", "random", "transfer"], "ground_truth": True, "config": TINY_ATTACK},
    "defense": {"methods": ["bat", "extra"], "algorithms": ["sp"], "seeds": [0], "steps": 160, "attack_states": 1,
                "random_states": 1, "ppo": TINY_PPO, "attack": TINY_ATTACK,
                "kickstart": {"trajectories": 2, "trajectory_steps": 20, "epochs": 2, "batch_size": 64}},
}


def test_shipped_specs_load() -> None:
    assert {"laptop", "paper", "defense", "queue"} <= set(shipped_specs())
    paper = load_spec("paper")
    assert len(paper.layouts) == 6 and paper.seeds == (0, 1, 2, 3, 4) and paper.train.sp_steps == 10_000_000
    assert paper.attack.config.k_random == 40 and paper.defense.steps == 8_000_000
    assert all(paper.partners(layout) == (0, 1, 2, 3) for layout in paper.layouts)  # an FCP pool of 4 partners
    rows = {t.id.split("/")[1].rsplit("-s", 1)[0] for t in expand(paper) if t.kind == "defend"}
    assert rows == {"bat_sp", "bat_fcp", "extra_sp", "extra_fcp", "divstart_sp", "radial_sp"}  # Table I's six rows
    assert paper.defense.budget("radial", "cross") == 10_000_000 and paper.defense.budget("bat", "cross") == 8_000_000
    laptop = load_spec("laptop")
    assert laptop.train.reuse and laptop.partners("coordination_ring") == (0, 1, 3)


@pytest.mark.parametrize("change, message", [
    ({"layouts": ["atlantis"]}, "unknown layout 'atlantis'"),
    ({"layouts": []}, "'layouts' is required"),
    ({"colour": "red"}, "unknown key(s) ['colour'] in [top level]"),
    ({"seeds": [-1]}, "'seeds' must be a non-empty list"),
    ({"algorithms": ["ppo"]}, "unknown algorithm 'ppo'"),
    ({"attack": {"methods": ["magic"]}}, "unknown attack method 'magic'"),
    ({"attack": {"config": {"budget": 0}}}, "[attack.config]: the budget must be at least 1"),
    ({"attack": {"config": {"warp": 1}}}, "unknown key(s) ['warp'] in [attack.config]"),
    ({"defense": {"methods": ["prayer"]}}, "unknown defense method 'prayer'"),
    ({"defense": {"algorithms": ["fcp"]}}, "defense.algorithms has 'fcp'"),
    ({"train": {"sp_steps": 0}}, "train.sp_steps must be a positive integer"),
    ({"layout_seeds": {"cross": [0]}}, "layout_seeds names layout 'cross', which is not in the spec's 'layouts'"),
    ({"layout_fcp_seeds": {"cramped_room": []}}, "'layout_fcp_seeds.cramped_room' must be a non-empty list"),
    ({"train": {"layout_sp_steps": {"cramped_room": -5}}}, "train.layout_sp_steps.cramped_room must be a positive"),
    ({"train": {"ppo": {"ent_coef": 0.1}}}, "unknown PPOConfig field(s) ['ent_coef'] in train.ppo"),
    ({"train": {"layout_ppo": {"cramped_room": {"lr": 1}}}}, "unknown PPOConfig field(s) ['lr'] in train.layout_ppo"),
    ({"train": {"fcp_self_play_share_start": 1.5}}, "train.fcp_self_play_share_start must be a number between 0"),
    ({"train": {"layout_fcp_self_play_share": {"cramped_room": "half"}}}, "must be a number between 0 and 1"),
    ({"defense": {**TINY["defense"], "parents": {"cramped_room": ["fcp-s0"]}}}, "defense.parents.cramped_room has"),
    ({"defense": {**TINY["defense"], "parents": {"cramped_room": "sp-s0"}}}, "must be a non-empty list of agent"),
    ({"defense": {**TINY["defense"], "method_steps": {"prayer": 5}}}, "method_steps names unknown defense method"),
    ({"defense": {**TINY["defense"], "layout_method_steps": {"cramped_room": {"radial": 0}}}},
     "defense.layout_method_steps.cramped_room.radial must be a positive integer"),
    ({"defense": {**TINY["defense"], "method_algorithms": {"extra": ["fcp"]}}}, "method_algorithms.extra must list"),
    ({"measure": {"everything": True}}, "unknown key(s) ['everything'] in [measure]"),
])
def test_bad_specs_get_clear_errors(change, message) -> None:
    with pytest.raises(ValueError) as error:
        parse_spec({**TINY, **change})
    assert message in str(error.value)


def test_bad_spec_files(tmp_path) -> None:
    with pytest.raises(ValueError, match="neither a shipped spec"):
        load_spec(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("layouts = [\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_spec(broken)


def test_expansion_orders_dependencies_first() -> None:
    spec = parse_spec({**TINY, "algorithms": ["sp", "fcp"], "fcp_seeds": [0],
                       "defense": {**TINY["defense"], "methods": ["bat", "radial"], "algorithms": ["sp", "fcp"]}})
    tasks = expand(spec)
    ids = [t.id for t in tasks]
    assert len(ids) == len(set(ids))
    position = {t: i for i, t in enumerate(ids)}
    for task in tasks:
        assert all(position[d] < position[task.id] for d in task.deps), task.id
    by_id = {t.id: t for t in tasks}
    assert set(by_id["train:cramped_room/fcp-s0"].deps) == {"train:cramped_room/sp-s0", "train:cramped_room/sp-s1"}
    assert set(by_id["attack:cramped_room/sp-s0"].deps) == {"train:cramped_room/sp-s0", "train:cramped_room/sp-s1"}
    assert "defend:cramped_room/radial_sp-s0" in by_id and "defend:cramped_room/radial_fcp-s0" not in by_id
    assert by_id["measure:cramped_room/bat_fcp-s0"].deps == ("defend:cramped_room/bat_fcp-s0",)
    assert "measure:cramped_room/fcp-s0" in by_id  # the original beside its defended versions


def _run(tmp_path: Path, backend, name: str):
    spec = parse_spec(TINY)
    work = tmp_path / name
    context = {"agents_root": str(work / "agents"), "work_dir": str(work / "work"), "out_dir": str(work / "out"),
               "threads": "1"}
    work.mkdir(parents=True)
    store = ResultStore(f"sqlite:///{work / 'results.db'}")
    events: list[dict] = []
    results = run_grid(spec, backend, store, context, progress=events.append)
    return spec, results, store, context, events


def _numbers(value):
    """Results without what may differ between runs: wall-clock seconds (at any depth) and file locations."""
    if isinstance(value, dict):
        return {k: _numbers(v) for k, v in value.items() if k not in ("seconds", "document", "source", "key")}
    if isinstance(value, list):
        return [_numbers(v) for v in value]
    return value


@pytest.mark.slow
def test_tiny_grid_end_to_end_skips_what_is_done_and_ray_agrees(tmp_path) -> None:
    backend = LocalBackend(workers=2)
    try:
        spec, results, store, context, events = _run(tmp_path, backend, "local")
        assert all(e["status"] == "done" for e in results.values()), {k: e.get("error") for k, e in results.items()}
        assert set(results) == {t.id for t in expand(spec)}
        assert events[-1]["done"] == len(results) and events[-1]["running"] == 0
        attack = results["attack:cramped_room/sp-s0"]["result"]
        document = json.loads(Path(attack["document"]).read_text())
        assert set(document["methods"]) == {"first-order", "random", "transfer"}
        assert document["methods"]["transfer"]["sources"] == ["cramped_room/sp-s1"]
        cells = results["measure:cramped_room/bat_sp-s0"]["result"]["cells"]
        assert set(cells) == {"No attack", "Random", "Our attack"}
        executed = [t for t, e in results.items() if not e.get("skipped")]
        assert sorted(r["task_id"] for r in store.rows("tiny")) == sorted(executed)  # recorded under their keys
        # the original's cells are read from its attack document (same settings), the attack it waits for
        assert results["measure:cramped_room/sp-s0"]["skipped"] and "measure:cramped_room/sp-s0" not in executed
        assert results["measure:cramped_room/sp-s0"]["result"]["cells"]["Our attack"] == {
            k: document["methods"]["first-order"]["evaluation"][k] for k in ("mean", "se")}
        written = write_report(spec, results, Path(context["out_dir"]) / "report", command="test", wall_clock_s=1.0,
                               backend="local")
        names = {p.name for p in written}
        assert {"attack.md", "attack.html", "defense.md", "defense.html", "README.md"} <= names
        table = (Path(context["out_dir"]) / "report" / "defense.md").read_text()
        assert "BAT+SP" in table and "Extra SP" in table
        # Rerun: the agents are reused from their files, every other task is found in the store under the same key;
        # nothing runs again.
        again = run_grid(spec, backend, store, context)
        assert all(e.get("skipped") for e in again.values())
        trained = json.loads((Path(context["agents_root"]) / "cramped_room" / "sp-s0.json").read_text())["steps"]
        assert again["train:cramped_room/sp-s0"]["result"]["steps"] == trained  # the reused agent's own budget
        write_report(spec, again, Path(context["out_dir"]) / "report", command="test", wall_clock_s=1.0,
                     backend="local")
        readme = (Path(context["out_dir"]) / "report" / "README.md").read_text()
        assert f"| train:cramped_room/sp-s0 | done | 0.0 | reused ({trained:,} steps) |" in readme
        assert {k: e["key"] for k, e in again.items()} == {k: e["key"] for k, e in results.items()}
    finally:
        backend.close()
    pytest.importorskip("ray")
    from core.experiments.backends import RayBackend

    ray_backend = RayBackend("local", num_cpus=2)
    try:
        _, ray_results, _, _, _ = _run(tmp_path, ray_backend, "ray")
    finally:
        ray_backend.close()
    assert _numbers({k: e["result"] for k, e in ray_results.items()}) == _numbers(
        {k: e["result"] for k, e in results.items()})


@pytest.mark.slow
def test_a_failing_task_is_retried_then_reported_and_blocks_only_its_dependants(tmp_path) -> None:
    spec = replace(parse_spec({**TINY, "seeds": [0], "attack": {**TINY["attack"], "methods": ["first-order"]},
                               "defense": {**TINY["defense"], "methods": ["extra"]}}), max_attempts=2)
    work = tmp_path / "fail"
    work.mkdir()
    context = {"agents_root": str(work / "agents"), "work_dir": str(work / "work"), "out_dir": str(work / "out"),
               "threads": "1"}
    (work / "agents" / "cramped_room").mkdir(parents=True)
    # A corrupt existing agent: reused (reuse=True), so its attack and its defense fail to load it.
    (work / "agents" / "cramped_room" / "sp-s0.safetensors").write_bytes(b"not a checkpoint")
    (work / "agents" / "cramped_room" / "sp-s0.json").write_text(json.dumps({"weights_sha256": "x"}))
    backend = LocalBackend(workers=1)
    try:
        results = run_grid(spec, backend, ResultStore(f"sqlite:///{work / 'r.db'}"), context)
    finally:
        backend.close()
    assert results["train:cramped_room/sp-s0"]["status"] == "done"  # reused as it is
    attack = results["attack:cramped_room/sp-s0"]
    assert attack["status"] == "failed" and attack["attempts"] == 2 and attack["error"]
    assert results["defend:cramped_room/extra_sp-s0"]["status"] == "failed"
    assert results["measure:cramped_room/extra_sp-s0"]["status"] == "blocked"



SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints"
# Trained before double_counters' recipe settled on 4.5M steps of shaping (their sidecars record 3M).
EARLIER_RECIPES = {(f"train:double_counters/sp-s{seed}", "shaping_horizon") for seed in (0, 1)}


def test_queue_spec_holds_every_shipped_agents_recipe() -> None:
    from dataclasses import asdict

    from core.training.ppo import PPOConfig

    tasks = expand(load_spec("queue"), SHIPPED)
    shipped = sorted(p.relative_to(SHIPPED).with_suffix("").as_posix() for p in SHIPPED.glob("*/*.safetensors")
                     if not p.stem.endswith(("-init", "-mid")))
    assert sorted(t.params["agent"] for t in tasks if t.kind in ("train", "defend")) == shipped
    differ = set()
    for task in tasks:
        if task.kind not in ("train", "defend"):
            continue
        meta = json.loads((SHIPPED / f"{task.params['agent']}.json").read_text())
        recorded = meta["training_args"]
        if task.kind == "defend":
            assert recorded["total_steps"] == task.params["steps"], task.id
            continue
        config = asdict(PPOConfig(total_steps=task.params["steps"], seed=task.params["seed"], **task.params["ppo"]))
        for name in ("total_steps", "ent_coef_start", "ent_coef_end", "shaping_horizon", "bf16", "seed"):
            if config[name] != recorded[name]:
                differ.add((task.id, name))
        if task.params["algorithm"] == "fcp":
            partners = [p for p in meta["partners"] if not p.endswith(("-init", "-mid"))]
            assert partners == task.params["partners"], task.id
            assert meta["self_play_share"] == task.params["self_play_share"], task.id
            start = meta.get("self_play_share_start", meta["self_play_share"])
            assert start == task.params.get("self_play_share_start"), task.id
    assert differ == EARLIER_RECIPES


def test_queue_spec_runs_nothing_on_the_shipped_checkpoints(tmp_path) -> None:
    from core.experiments.committed import REPO

    spec = load_spec("queue")
    context = {"agents_root": str(SHIPPED), "work_dir": str(tmp_path), "out_dir": str(REPO / spec.out),
               "threads": "1"}
    results = run_grid(spec, NoRunBackend(), ResultStore("sqlite://"), context)
    assert len(results) == 120 and all(e["status"] == "done" and e["skipped"] for e in results.values())
    assert results["attack:cross/fcp-s1"]["result"]["document"].endswith("cross__fcp-s1/attack.json")
    assert results["measure:double_counters/radial_sp-s0"]["result"]["cells"]["No attack"]["mean"] == 0.0
    written = write_report(spec, results, tmp_path / "report", command="batlab reproduce --spec queue",
                           wall_clock_s=0.0, backend="none")
    for name in ("attack.md", "defense.md"):  # Figure 4 and Table I as committed, but for the command line
        ours = (tmp_path / "report" / name).read_text().splitlines()
        committed = (REPO / "docs" / "results" / name).read_text().splitlines()
        assert ours[3:] == committed[3:] and ours[2] == "Regenerate: `batlab reproduce --spec queue`"
    assert "README.md" not in {p.name for p in written}
    (tmp_path / "agents").mkdir()  # no agents: everything would be trained, attacked, defended, measured
    empty = {**context, "agents_root": str(tmp_path / "agents")}
    planned = run_grid(spec, NoRunBackend(), ResultStore("sqlite://"), empty, plan=True)
    assert {e["status"] for e in planned.values()} == {"planned"} and len(planned) == 120
    assert planned["attack:cross/sp-s0"]["after"] == ["train:cross/sp-s0", "train:cross/sp-s2", "train:cross/sp-s3"]


def test_expansion_follows_per_layout_seeds_budgets_and_parents() -> None:
    spec = parse_spec({**TINY, "layouts": ["cramped_room", "cross"], "algorithms": ["sp", "fcp"],
                       "layout_seeds": {"cross": [0, 2]}, "layout_fcp_seeds": {"cross": [1]},
                       "train": {"sp_steps": 160, "fcp_steps": 320, "layout_sp_steps": {"cross": 480},
                                 "fcp_self_play_share": 0.5, "fcp_self_play_share_start": 1.0,
                                 "layout_fcp_self_play_share": {"cramped_room": 0.25},
                                 "layout_fcp_self_play_share_start": {"cramped_room": 0.25}},
                       "defense": {**TINY["defense"], "methods": ["bat", "extra", "radial"],
                                   "algorithms": ["sp", "fcp"], "parents": {"cross": ["sp-s2", "fcp-s1"]},
                                   "method_algorithms": {"extra": ["sp"]}, "method_steps": {"radial": 400},
                                   "layout_method_steps": {"cross": {"radial": 800}}}})
    by_id = {t.id: t for t in expand(spec)}
    assert by_id["train:cross/sp-s2"].params["steps"] == 480
    assert by_id["train:cramped_room/sp-s1"].params["steps"] == 160
    fcp = by_id["train:cross/fcp-s1"].params
    assert fcp["partners"] == ["cross/sp-s0", "cross/sp-s2"] and fcp["steps"] == 320
    assert (fcp["self_play_share"], fcp["self_play_share_start"]) == (0.5, 1.0)
    assert by_id["train:cramped_room/fcp-s0"].params["self_play_share_start"] == 0.25
    assert "attack:cross/sp-s1" not in by_id and "attack:cross/fcp-s1" in by_id
    assert by_id["defend:cross/radial_sp-s2"].params["steps"] == 800
    assert by_id["defend:cramped_room/radial_sp-s0"].params["steps"] == 400
    assert by_id["defend:cross/bat_fcp-s1"].params["steps"] == 160
    assert "defend:cross/extra_fcp-s1" not in by_id and "defend:cross/extra_sp-s2" in by_id
    assert "defend:cross/bat_sp-s0" not in by_id  # cross's parents are named: sp-s2 and fcp-s1


def test_evaluate_task_plays_each_state_skips_done_ones_and_stops_when_cancelled() -> None:
    from core.agents.registry import load_agent
    from core.defense.jobs import CancelToken, JobCancelled
    from core.eval import evaluate
    from core.experiments.execute import execute
    from core.sim.layouts import load_layout
    from core.sim.perturb import apply_perturbations, units_from_json
    from core.sim.state import initial_state

    units = [{"kind": "onion", "x": 1, "y": 0}]
    params = {"agent": "coordination_ring/sp-s0", "games": 2, "steps": 20, "seed": 3,
              "states": [{"id": 1, "units": units}, {"id": 2, "units": []}], "done": {"2": {"mean": -1.0, "se": 0}}}
    context = {"agents_root": str(SHIPPED), "threads": "1"}
    events: list[dict] = []
    result = execute("evaluate", params, context, progress=events.append)
    model, _ = load_agent("coordination_ring/sp-s0")
    ring = load_layout("coordination_ring")
    start = apply_perturbations(ring, initial_state(ring), units_from_json(units))
    expected = evaluate(model, ring, games=2, steps=20, start_states=[start], seed=3)
    assert result["evaluations"] == [{"mean": expected.mean, "se": expected.se, "games": 2, "steps": 20},
                                     {"mean": -1.0, "se": 0}]
    assert [(e["scenario_id"], e["done"], e["total"]) for e in events] == [(1, 1, 2)]
    played: list = []
    again = execute("evaluate", {**params, "done": {}}, context,
                    evaluate_state=lambda p, entry: played.append(entry["id"]) or {"mean": 1.0, "se": 0.0})
    assert played == [1, 2] and again["evaluations"] == [{"mean": 1.0, "se": 0.0}] * 2
    cancel = CancelToken()
    cancel.cancel()
    with pytest.raises(JobCancelled, match="cancelled after 0 of 2"):
        execute("evaluate", {**params, "done": {}}, context, cancel=cancel)
    with pytest.raises(ValueError, match="unknown task kind 'dream'"):
        execute("dream", {}, context)
