"""The experiment grid: spec parsing and validation, task expansion and order, a tiny grid end to end on the local
backend, skip-if-done on rerun, and the same grid on Ray in local mode giving identical results."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from core.experiments.backends import LocalBackend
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
    assert {"laptop", "paper"} <= set(shipped_specs())
    paper = load_spec("paper")
    assert len(paper.layouts) == 6 and paper.seeds == (0, 1, 2, 3, 4) and paper.train.sp_steps == 10_000_000
    assert paper.attack.config.k_random == 40 and paper.defense.steps == 8_000_000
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
        return {k: _numbers(v) for k, v in value.items() if k not in ("seconds", "document", "key")}
    if isinstance(value, list):
        return [_numbers(v) for v in value]
    return value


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
        assert len(store.rows("tiny")) == len(results)  # every executed task is recorded under its key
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
