"""BAT's losses, the kick-start, interval bounds for RADIAL-PPO, and the defense job API end to end."""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace

import pytest
import torch
from torch.nn import functional as F

from core.agents.checkpoint import CHECKPOINT_ROOT
from core.agents.network import ActorCritic, NetworkConfig
from core.agents.registry import load_agent
from core.attack.engine import AttackConfig
from core.defense.config import FINETUNE_LEARNING_RATE, FINETUNE_VF_COEF, DefenseSpec, KickstartConfig
from core.defense.ibp import interval_bounds, radial_epsilon, radial_loss_hook, worst_case_log_probs
from core.defense.jobs import CancelToken, JobCancelled, run
from core.defense.kickstart import kickstart, kickstart_dataset, policy_kl
from core.defense.losses import clean_loss, kickstart_loss, kl_divergence, perturbed_loss
from core.sim.layouts import load_layout
from core.sim.perturb import UnitPerturbation, apply_where_free
from core.sim.state import initial_state
from core.training.ppo import ppo_loss


def test_kl_direction_and_temperature() -> None:
    teacher = torch.tensor([[2.0, 0.0, -1.0]])
    student = torch.tensor([[0.0, 1.0, 0.0]])
    p, q = F.softmax(teacher, -1), F.softmax(student, -1)
    assert kl_divergence(teacher, student).item() == pytest.approx(float((p * (p / q).log()).sum()))
    assert kl_divergence(teacher, student).item() != pytest.approx(float((q * (q / p).log()).sum()))
    p_t = F.softmax(teacher / 1.5, -1)
    expected = float((p_t * (p_t / q).log()).sum())
    assert kl_divergence(teacher, student, temperature=1.5).item() == pytest.approx(expected)
    assert kl_divergence(teacher, teacher).item() == pytest.approx(0.0, abs=1e-7)
    with pytest.raises(ValueError, match="temperature"):
        kl_divergence(teacher, student, temperature=0.0)


def test_value_terms_l1_and_hinge() -> None:
    logits = torch.zeros(2, 6)
    v = torch.tensor([10.0, -10.0])
    assert clean_loss(logits, v, logits, v + torch.tensor([1.0, -3.0])).item() == pytest.approx(2.0)
    # |V - V_s(s_hat)| within alpha |V| = 0.5 costs nothing; beyond it only the excess counts.
    assert perturbed_loss(logits, v, logits, v + 0.4, alpha=0.05).item() == pytest.approx(0.0)
    assert perturbed_loss(logits, v, logits, v + torch.tensor([2.0, -1.5]), alpha=0.05).item() == pytest.approx(
        ((2.0 - 0.5) + (1.5 - 0.5)) / 2)
    total, l_o, l_p = kickstart_loss(logits, v, logits, v + 1.0, logits, v + 2.0, beta=2.0)
    assert total.item() == pytest.approx(l_o.item() + 2.0 * l_p.item())
    with pytest.raises(ValueError, match="alpha"):
        perturbed_loss(logits, v, logits, v, alpha=-0.1)


def test_apply_where_free_adds_objects_only_to_free_cells() -> None:
    ring = load_layout("coordination_ring")
    states = initial_state(ring, 2)
    states.objects[1, ring.cell_index((1, 0))] = 2  # an object already on that counter in game 1
    out = apply_where_free(ring, states, [UnitPerturbation("onion", 1, 0), UnitPerturbation("pot_onions", 3, 0, 3)])
    onion = int(out.objects[0, ring.cell_index((1, 0))])
    assert onion != 0 and int(out.objects[1, ring.cell_index((1, 0))]) == 2
    assert out.pot_onions[:, ring.cell_index((3, 0))].tolist() == [3, 3]
    assert int(states.objects[0, ring.cell_index((1, 0))]) == 0  # the input is untouched


def test_interval_bounds_contain_every_output_in_the_ball() -> None:
    torch.manual_seed(0)
    model = ActorCritic(NetworkConfig(5, 5))
    obs = torch.randint(0, 3, (8, 26, 5, 5)).float()
    eps = 0.05
    lo, hi, v_lo, v_hi = interval_bounds(model, obs, eps)
    assert (lo <= hi).all() and (v_lo <= v_hi).all()
    assert lo.shape == (8, 6) and v_lo.shape == (8,)  # the first layer's shared radius broadcasts over the batch
    one_by_one = [interval_bounds(model, obs[i:i + 1], eps) for i in range(8)]
    for got, alone in zip((lo, hi, v_lo, v_hi), zip(*one_by_one, strict=True), strict=True):
        assert torch.allclose(got, torch.cat(alone), atol=1e-6)
    for _ in range(20):
        noisy = obs + (torch.rand_like(obs) * 2 - 1) * eps
        logits, values = model(noisy)
        assert (logits >= lo - 1e-5).all() and (logits <= hi + 1e-5).all()
        assert (values >= v_lo - 1e-5).all() and (values <= v_hi + 1e-5).all()
        actions = torch.randint(6, (8,))
        log_p = F.log_softmax(logits, -1).gather(1, actions.unsqueeze(1)).squeeze(1)
        low = worst_case_log_probs(lo, hi, actions, torch.ones(8, dtype=torch.bool))
        high = worst_case_log_probs(lo, hi, actions, torch.zeros(8, dtype=torch.bool))
        assert (low <= log_p + 1e-5).all() and (log_p <= high + 1e-5).all()
    exact = interval_bounds(model, obs, 0.0)
    assert torch.allclose(exact[0], exact[1]) and torch.allclose(exact[0], model(obs)[0], atol=1e-5)


def test_radial_epsilon_follows_the_radial_authors_schedule() -> None:
    assert radial_epsilon(0.0) == radial_epsilon(0.1) == 0  # plain PPO for the first 10%
    assert radial_epsilon(0.8) == radial_epsilon(1.0) == pytest.approx(1 / 255)
    grid = [0.1 + 0.7 * i / 1000 for i in range(1, 1000)]
    values = [radial_epsilon(f) for f in grid]
    assert all(a < b for a, b in itertools.pairwise(values)) and values[0] < 1e-9  # rising from ~1e-10
    mid, h = 0.1 + 0.7 * 0.25, 1e-7  # exponential before the mid point, linear after: joined with equal slopes
    left = (radial_epsilon(mid - h) - radial_epsilon(mid - 2 * h)) / h
    right = (radial_epsilon(mid + 2 * h) - radial_epsilon(mid + h)) / h
    assert left == pytest.approx(right, rel=1e-3)
    assert radial_epsilon(0.5) == pytest.approx(radial_epsilon(mid) + (1 / 255 - radial_epsilon(mid)) * (0.5 - mid)
                                                 / (0.8 - mid))
    with pytest.raises(ValueError, match="bad RADIAL schedule"):
        radial_epsilon(0.5, start=0.9, end=0.8)


def test_radial_loss_replaces_part_of_the_policy_term_only() -> None:
    torch.manual_seed(0)
    model = ActorCritic(NetworkConfig(5, 5))
    obs = torch.randint(0, 3, (16, 26, 5, 5)).float()
    logits, values = model(obs)
    actions = torch.randint(6, (16,))
    old = F.log_softmax(logits, -1).gather(1, actions.unsqueeze(1)).squeeze(1).detach() + 0.05 * torch.randn(16)
    batch = {"obs": obs, "actions": actions, "old_logprobs": old, "advantages": torch.randn(16),
             "returns": torch.randn(16), "logits": logits, "values": values}
    loss, stats = ppo_loss(logits, values, actions, old, batch["advantages"], batch["returns"], clip_coef=0.2,
                           vf_coef=0.5, ent_coef=0.01)
    hook = radial_loss_hook()
    assert hook(model, {**batch, "fraction": 0.05}, loss, stats) is loss  # epsilon 0: PPO itself
    total = hook(model, {**batch, "fraction": 0.9}, loss, stats)  # epsilon 1/255
    assert total > loss and stats["charts/radial_eps"] == pytest.approx(1 / 255)
    assert stats["losses/radial_worst_policy"] > stats["losses/policy"] and stats["losses/radial_logit_width"] > 0
    assert (total - loss).item() == pytest.approx(0.5 * (stats["losses/radial_worst_policy"] - stats["losses/policy"]),
                                                  rel=1e-4)
    model.zero_grad()
    (total - loss).backward()
    assert model.value_head.weight.grad is None or not model.value_head.weight.grad.any()  # the value is not bounded
    assert model.logits_head.weight.grad.abs().sum() > 0
    fixed = radial_loss_hook(fixed_eps=1 / 255)(model, {**batch, "fraction": 0.0}, loss, stats)  # the benchmark's
    assert fixed.item() == pytest.approx(total.item())
    with pytest.raises(ValueError, match="must be positive"):
        radial_loss_hook(fixed_eps=0.0)


TINY_KICKSTART = KickstartConfig(trajectories=4, trajectory_steps=60, epochs=4, batch_size=256)


def test_kickstart_lowers_validation_loss_and_stays_close_on_clean_states() -> None:
    teacher, _ = load_agent("coordination_ring/sp-s0")
    ring = load_layout("coordination_ring")
    perturbed = [[UnitPerturbation("onion", 1, 0), UnitPerturbation("dish", 2, 0)],
                 [UnitPerturbation("pot_onions", 3, 0, 2)]]
    config = replace(TINY_KICKSTART, epochs=8)
    data = kickstart_dataset(teacher, ring, perturbed, config, seed=0)
    assert data.clean.shape == data.perturbed.shape and not torch.equal(data.clean, data.perturbed)
    student, summary = kickstart(teacher, data, config, seed=0)
    assert summary["best_val_loss"] < 0.5 * summary["initial_val_loss"]
    # Close to the original on clean states: within the teacher's own KL between clean and perturbed states.
    with torch.no_grad():
        reference = float(kl_divergence(teacher(data.clean)[0], teacher(data.perturbed)[0]).mean())
    assert policy_kl(teacher, student, data.clean) < reference
    assert not any(math.isnan(r["val_loss"]) for r in summary["history"])
    with pytest.raises(ValueError, match="perturbed set is empty"):
        kickstart_dataset(teacher, ring, [], TINY_KICKSTART)


# The kick-start dataset of coordination_ring/sp-s0 from BAT's perturbed set, 4 x 100 steps, as the job made it
# before the kick-start reused scoring's trajectories (sha256 of each tensor's bytes).
KICKSTART_REFERENCE = {
    "clean": "3e0d612b4c069453fe733c455342a6c50f37a715c5afcb2c2d81a83ab72774fd",
    "perturbed": "5accb931b8cd97b4e448344b75aa42cb89bce87bbe5108d2c6aec823ae86fac7",
    "teacher_logits": "af038724bd33cf6a75930992dc12d236c7351d6dab6c067084ca4f52ad240234",
    "teacher_values": "3b845a8782f85f468f3477658e321fc2e7f4d05a946f75183bef2710ea266b18",
    "trajectory": "5318f92e7eac7b53ec3a4c2f8ab27e470b22fca89a4543fd6224deb13f95fdee",
}


def test_the_kickstart_reuses_the_trajectories_scoring_recorded_and_builds_the_same_dataset(monkeypatch) -> None:
    """BAT scores the teacher (perturbed_start_set) and the kick-start needs the same games: with equal games, steps
    and seed they are not recorded again, and the dataset is bit for bit the one recorded afresh (and the one the job
    built before the reuse); with other steps they are recorded as before."""
    import hashlib

    from core.defense import kickstart as kickstart_module
    from core.defense.jobs import perturbed_start_set
    from core.sim.perturb import units_from_json

    spec = _tiny_spec("bat", kickstart=KickstartConfig(trajectories=4, trajectory_steps=100),
                      attack=AttackConfig(trajectories=4, trajectory_steps=100))
    teacher, _ = load_agent(spec.agent)
    ring = load_layout("coordination_ring")
    found = perturbed_start_set(teacher, ring, spec)
    sets = [units_from_json(u) for u in found.sets]
    recordings = []
    record = kickstart_module.collect_trajectories
    monkeypatch.setattr(kickstart_module, "collect_trajectories",
                        lambda *args, **kwargs: recordings.append(kwargs) or record(*args, **kwargs))
    reused = kickstart_dataset(teacher, ring, sets, spec.kickstart, seed=spec.seed, trajectories=found.trajectories)
    assert recordings == []
    fresh = kickstart_dataset(teacher, ring, sets, spec.kickstart, seed=spec.seed)
    assert len(recordings) == 1
    names = ("clean", "perturbed", "teacher_logits", "teacher_values", "trajectory")
    for name in names:
        assert torch.equal(getattr(reused, name), getattr(fresh, name)), name
    assert {n: hashlib.sha256(getattr(reused, n).contiguous().numpy().tobytes()).hexdigest() for n in names} \
        == KICKSTART_REFERENCE
    longer = replace(spec.kickstart, trajectory_steps=120)
    assert kickstart_dataset(teacher, ring, sets, longer, seed=spec.seed,
                             trajectories=found.trajectories).clean.shape[0] == 4 * 120 * 2
    assert len(recordings) == 2 and recordings[-1]["steps"] == 120
    kickstart_dataset(teacher, ring, sets, spec.kickstart, seed=1, trajectories=found.trajectories)
    assert len(recordings) == 3  # another seed: other games


def _tiny_spec(method: str, **changes) -> DefenseSpec:
    base = dict(
        method=method, agent="coordination_ring/sp-s0", steps=4 * 20 * 3, attack_states=2, random_states=1,
        kickstart=TINY_KICKSTART, attack=AttackConfig(trajectories=2, trajectory_steps=40),
        ppo={"num_envs": 4, "rollout_steps": 20, "horizon": 40, "checkpoint_every": 1}, eval_games=2, eval_steps=20,
    )
    return DefenseSpec(**{**base, **changes})


def test_bat_job_end_to_end_with_progress_cancel_and_resume(tmp_path) -> None:
    spec = _tiny_spec("bat")
    events: list[dict] = []
    cancel = CancelToken()

    def listen(event: dict) -> None:
        events.append(event)
        if event["stage"] == "finetune" and event["update"] == 1:
            cancel.cancel()

    with pytest.raises(JobCancelled, match="after update 1 of 3"):
        run(spec, listen, cancel, job_dir=tmp_path / "job", out_root=tmp_path / "agents")
    assert not (tmp_path / "agents").exists()  # nothing half-written
    stages = [e["stage"] for e in events]
    assert stages.index("perturbed_set") < stages.index("kickstart") < stages.index("finetune")
    assert [e["epoch"] for e in events if e["stage"] == "kickstart"] == [1, 2, 3, 4]
    resumed: list[dict] = []
    new_id = run(spec, resumed.append, job_dir=tmp_path / "job", out_root=tmp_path / "agents")
    assert new_id == "coordination_ring/bat_sp-s0"
    assert [e["update"] for e in resumed if e["stage"] == "finetune"] == [2, 3]
    assert not [e for e in resumed if e["stage"] == "kickstart"]  # the finished kick-start is not redone
    assert resumed[-1]["stage"] == "done"
    sidecar = json.loads((tmp_path / "agents" / "coordination_ring" / "bat_sp-s0.json").read_text())
    assert sidecar["parent"] == "coordination_ring/sp-s0" and sidecar["defense"] == "bat"
    assert len(sidecar["perturbed_set"]) == 3 and "best_epoch" in sidecar["kickstart"]
    assert sidecar["training_args"]["learning_rate"] == FINETUNE_LEARNING_RATE == 1e-4  # not training's 5e-4
    assert sidecar["training_args"]["vf_coef"] == FINETUNE_VF_COEF == 0.05  # not training's 0.5
    load_agent(new_id, root=tmp_path / "agents")
    with pytest.raises(ValueError, match="different specification"):
        run(_tiny_spec("bat", steps=160), job_dir=tmp_path / "job", out_root=tmp_path / "agents")


@pytest.mark.parametrize("method", ["extra", "divstart", "radial"])
@pytest.mark.slow
def test_baseline_jobs_write_agents(tmp_path, method: str) -> None:
    events: list[dict] = []
    new_id = run(_tiny_spec(method), events.append, job_dir=tmp_path / "job", out_root=tmp_path / "agents")
    assert new_id == f"coordination_ring/{method}_sp-s0"
    sidecar = json.loads((tmp_path / "agents" / "coordination_ring" / f"{method}_sp-s0.json").read_text())
    assert ("perturbed_set" in sidecar) == (method == "divstart")
    # RADIAL trains without the collapse guard (its decline as epsilon grows is its own); the fine-tunes keep it.
    used = json.loads((tmp_path / "job" / "finetune" / "train_state.json").read_text())["config"]
    assert used["collapse_guard"] is (method != "radial")
    if method == "radial":
        assert any("losses/radial_worst_policy" in e for e in events if e["stage"] == "finetune")


@pytest.mark.slow
def test_radial_trains_with_the_entropy_schedule_of_the_agent_it_is_compared_with(tmp_path) -> None:
    spec = _tiny_spec("radial", agent="double_rings/sp-s0")
    run(spec, job_dir=tmp_path / "job", out_root=tmp_path / "agents")
    used = json.loads((tmp_path / "job" / "finetune" / "train_state.json").read_text())["config"]
    parent = json.loads((CHECKPOINT_ROOT / "double_rings" / "sp-s0.json").read_text())["training_args"]
    assert (used["ent_coef_start"], used["ent_coef_end"]) == (parent["ent_coef_start"], parent["ent_coef_end"]) == (
        0.1, 0.01)


def test_defense_refuses_bad_input(tmp_path) -> None:
    for spec, message in [
        (_tiny_spec("magic"), "unknown defense method"),
        (_tiny_spec("bat", attack_states=0, random_states=0), "perturbed set is empty"),
        (_tiny_spec("bat", steps=0), "steps must be at least 1"),
        (_tiny_spec("bat", kickstart=KickstartConfig(temperature=0)), "temperature T must be positive"),
        (_tiny_spec("bat", kickstart=KickstartConfig(alpha=-1)), "alpha must be non-negative"),
        (_tiny_spec("bat", attack=AttackConfig(budget=0)), "budget must be at least 1"),
        (_tiny_spec("bat", agent="nowhere/sp-s0"), "unknown agent"),
    ]:
        with pytest.raises(ValueError, match=message):
            run(spec, job_dir=tmp_path / "job", out_root=tmp_path / "agents")
        assert not (tmp_path / "job").exists() and not (tmp_path / "agents").exists()


COMMITTED_DOCUMENT = CHECKPOINT_ROOT.parent / "docs" / "results" / "attacks" / "coordination_ring__sp-s0" / "attack.json"


def attack_document(no_attack: float, random: float | None, ours: float | None, *, why: str | None = None,
                    **top) -> dict:
    """A committed attack document with its three cells replaced (s.e. 1): a method with no mean is not evaluated;
    ``why`` makes ours a method that found no state; ``top`` replaces top-level fields."""
    document = json.loads(COMMITTED_DOCUMENT.read_text())

    def evaluation(mean: float) -> dict:
        return {**document["no_attack"], "mean": mean, "se": 1.0}

    methods = {}
    for name, mean in (("random", random), ("first-order", ours)):
        methods[name] = {k: v for k, v in document["methods"][name].items() if k != "evaluation"}
        if mean is not None:
            methods[name]["evaluation"] = evaluation(mean)
    if why is not None:
        methods["first-order"] = {**methods["first-order"], "states": [], "no_state": why}
    return {**document, "no_attack": evaluation(no_attack), "methods": methods, **top}


TINY_MEASURE = {"trajectories": 2, "trajectory_steps": 40, "eval_games": 2, "eval_steps": 20, "k": 2, "k_random": 2}


def _table_spec(tmp_path, **measure):
    from core.experiments.spec import parse_spec

    return parse_spec({"name": "table", "layouts": ["coordination_ring"], "algorithms": [], "summary": False,
                       "defense": {"methods": [], "attack": TINY_MEASURE},
                       "measure": {"shipped": True, "measurements": str(tmp_path / "measurements.json"), **measure}})



def _cells_of(results: dict) -> dict:
    return {task_id: entry["result"]["cells"] for task_id, entry in results.items()}


@pytest.mark.slow
def test_table_one_spec_measures_tabulates_exports_and_reads_back(tmp_path) -> None:
    import shutil

    from core.defense.table import figure, markdown, pool
    from core.experiments.backends import InlineBackend, LocalBackend, NoRunBackend
    from core.experiments.report import write_report
    from core.experiments.runner import export_measurements, run_grid
    from core.experiments.store import ResultStore

    root = tmp_path / "agents"
    (root / "coordination_ring").mkdir(parents=True)
    for suffix in (".safetensors", ".json"):
        shutil.copy(CHECKPOINT_ROOT / "coordination_ring" / f"sp-s0{suffix}", root / "coordination_ring" / f"sp-s0{suffix}")
    for method in ("bat", "extra"):
        run(_tiny_spec(method), job_dir=tmp_path / f"job-{method}", root=root, out_root=root)
    (root / "coordination_ring" / "sp-s1.json").write_text((root / "coordination_ring" / "sp-s0.json").read_text())
    shutil.copy(root / "coordination_ring" / "sp-s0.safetensors", root / "coordination_ring" / "sp-s1.safetensors")
    spec = _table_spec(tmp_path)
    context = {"agents_root": str(root), "work_dir": str(tmp_path / "work"), "out_dir": str(tmp_path / "out"),
               "threads": "1"}
    threads = torch.get_num_threads()
    try:  # one torch thread, as every task sets for itself
        results = run_grid(spec, InlineBackend(), ResultStore("sqlite://"), context)
    finally:
        torch.set_num_threads(threads)
    assert sorted(results) == ["measure:coordination_ring/bat_sp-s0", "measure:coordination_ring/extra_sp-s0",
                               "measure:coordination_ring/sp-s0"]  # sp-s1 is not defended: no row
    assert all(e["status"] == "done" and not e.get("skipped") for e in results.values())
    assert len(export_measurements(spec, results, root)) == 3
    stored = json.loads((tmp_path / "measurements.json").read_text())
    assert export_measurements(spec, results, root) == []  # nothing new: the file is left as it is
    written = write_report(spec, results, tmp_path / "out", command="batlab reproduce --spec table",
                           wall_clock_s=1.0, backend="inline")
    assert sorted(p.name for p in written) == ["defense.html", "defense.md"]  # summary = false: no README
    text = (tmp_path / "out" / "defense.md").read_text()
    assert "| BAT+SP | Our attack |" in text and "/ 197.2 +- 10.9" in text  # ours beside the paper's
    assert "BAT+SP beats every baseline under our attack (Extra SP " in text and "clean score" in text
    agents = ", ".join(f"coordination_ring/{name}" for name in ("bat_sp-s0", "extra_sp-s0", "sp-s0"))
    assert f"Agents measured: {agents}" in text
    again = run_grid(spec, NoRunBackend(), ResultStore("sqlite://"), context)  # a fresh store: the file settles them
    assert _cells_of(again) == _cells_of(results)
    planned = run_grid(spec, NoRunBackend(), ResultStore("sqlite://"), context, plan=True)
    assert all(e["status"] == "done" for e in planned.values())
    (tmp_path / "measurements.json").unlink()
    planned = run_grid(spec, NoRunBackend(), ResultStore("sqlite://"), context, plan=True)
    assert {e["status"] for e in planned.values()} == {"planned"}
    backend = LocalBackend(workers=2)  # two agents at a time in worker processes: the same cells
    try:
        parallel = run_grid(spec, backend, ResultStore("sqlite://"), context)
    finally:
        backend.close()
    assert _cells_of(parallel) == _cells_of(results)
    assert len(stored) == 3
    bat = _cells_of(results)["measure:coordination_ring/bat_sp-s0"]
    table = pool({"BAT+SP": {"coordination_ring": [("coordination_ring/bat_sp-s0", bat)]}})
    assert markdown(table, layouts=("coordination_ring",)).count("| BAT+SP |") == 3
    figure(table, layouts=("coordination_ring",)).to_html()


def test_table_one_reads_an_agent_from_its_attack_document_when_settings_match(tmp_path) -> None:
    import shutil
    from dataclasses import asdict

    from core.agents.registry import list_agents
    from core.experiments.committed import cells_from_document

    root = tmp_path / "agents"
    (root / "coordination_ring").mkdir(parents=True)
    for suffix in (".safetensors", ".json"):
        shutil.copy(CHECKPOINT_ROOT / "coordination_ring" / f"sp-s0{suffix}", root / "coordination_ring" / f"sp-s0{suffix}")
    (agent,) = list_agents(root=root)
    config = asdict(AttackConfig(**TINY_MEASURE))

    document = attack_document(300.0, 200.0, 50.0, agent=agent["id"], agent_sha256=agent["weights_sha256"],
                               config={**config, "search_games": 7})  # the search attack's settings do not matter
    folder = tmp_path / "attacks" / "coordination_ring__sp-s0"
    folder.mkdir(parents=True)
    (folder / "attack.json").write_text(json.dumps(document))
    sha = agent["weights_sha256"]
    found = cells_from_document(agent["id"], sha, config, tmp_path / "attacks")
    assert found["Our attack"] == {"mean": 50.0, "se": 1.0} and found["No attack"]["mean"] == 300.0
    assert found["Random"] == {"mean": 200.0, "se": 1.0} and found["source"] == str(folder / "attack.json")
    for change in ({"k": 3}, {"eval_games": 100}, {"seed": 1}):  # other settings: not the same measurement
        assert cells_from_document(agent["id"], sha, {**config, **change}, tmp_path / "attacks") is None
    assert cells_from_document(agent["id"], "0" * 64, config, tmp_path / "attacks") is None
    del document["methods"]["random"]
    (folder / "attack.json").write_text(json.dumps(document))
    assert cells_from_document(agent["id"], sha, config, tmp_path / "attacks") is None  # Random not evaluated there


def test_measurements_export_keeps_entries_and_order_and_refuses_a_damaged_file(tmp_path) -> None:
    from core.experiments.committed import export_measurements, measurement_key, read_measurements

    path = tmp_path / "measurements.json"
    assert export_measurements(path, {"b": {"x": 2}, "a": {"x": 1}}) == ["b", "a"]
    assert export_measurements(path, {"a": {"x": 1}}) == [] and list(read_measurements(path)) == ["b", "a"]
    assert export_measurements(path, {"a": {"x": 3}, "c": {"x": 4}}) == ["a", "c"]
    assert read_measurements(path) == {"b": {"x": 2}, "a": {"x": 3}, "c": {"x": 4}}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["measurements.json"]  # no lock or temporary file left
    assert measurement_key("ring/sp-s0", "ab", {"k": 1, "budget": 3}) == 'ring/sp-s0@ab@{"budget": 3, "k": 1}'
    path.write_text("{not json")
    with pytest.raises(ValueError, match="measurements file .* is not valid JSON"):
        export_measurements(path, {"d": {}})
    assert path.read_text() == "{not json"


def test_table_one_spec_rebuilds_the_committed_table_from_committed_files(tmp_path) -> None:
    from core.defense.table import figure, markdown, pool, table_method
    from core.experiments.backends import NoRunBackend
    from core.experiments.committed import REPO
    from core.experiments.report import table_cells
    from core.experiments.runner import run_grid
    from core.experiments.spec import load_spec
    from core.experiments.store import ResultStore

    spec = load_spec("defense")
    context = {"agents_root": str(CHECKPOINT_ROOT), "work_dir": str(tmp_path), "out_dir": str(REPO / spec.out),
               "threads": "1"}
    results = run_grid(spec, NoRunBackend(), ResultStore("sqlite://"), context)
    measured: dict = {}
    for task_id, entry in sorted(results.items()):
        agent = entry["result"]["agent"]
        method = table_method(agent.split("/")[1].rsplit("-s", 1)[0])
        measured.setdefault(method, {}).setdefault(agent.split("/")[0], []).append((agent, table_cells(spec, entry)))
    committed = (REPO / "docs" / "results" / "defense.md").read_text()  # with its strongest-attack row
    assert markdown(pool(measured), layouts=spec.layouts, command="batlab reproduce --spec defense") == committed
    assert len(results) == 42
    figure(pool(measured), layouts=spec.layouts)


def test_table_one_leaves_a_cell_empty_when_the_attack_found_no_state() -> None:
    from core.defense.claims import claims
    from core.defense.table import document_cells as _cells
    from core.defense.table import markdown, pool

    why = "the frequency filter dropped all 32 units"
    empty = attack_document(34.8, 40.0, None, why=why)
    assert _cells(empty) == {"No attack": {"mean": 34.8, "se": 1.0}, "Random": {"mean": 40.0, "se": 1.0},
                             "Our attack": None, "no_state": {"Our attack": why}}
    with pytest.raises(ValueError, match="no evaluated 'first-order'"):  # neither evaluated nor said why
        _cells(attack_document(34.8, 40.0, None))
    full = _cells(attack_document(34.8, 40.0, 9.0))
    assert "no_state" not in full and full["Our attack"] == {"mean": 9.0, "se": 1.0}
    # a pooled cell with one agent lacking it is empty too, not the other agents' mean
    def attacked(mean: float) -> dict:
        return {**full, "Our attack": {"mean": mean, "se": 1.0}}

    results = pool({"RADIAL": {"ring": [("ring/radial_sp-s0", _cells(empty)), ("ring/radial_sp-s1", full)]},
                    "BAT+SP": {"ring": [("ring/bat_sp-s0", attacked(300.0))]},
                    "Div. Start": {"ring": [("ring/divstart_sp-s0", attacked(200.0))]}})
    assert results["RADIAL"]["ring"]["Our attack"] is None
    assert results["RADIAL"]["ring"]["Random"] == {"mean": 40.0, "se": 2 ** 0.5 / 2}
    assert results["RADIAL"]["ring"]["no_state"] == {"Our attack": [f"ring/radial_sp-s0: {why}"]}
    lines = claims(results, ["ring"])
    assert lines[0].startswith("- ring: BAT+SP beats every baseline under our attack (Div. Start 300.0 +- 1.0 vs")
    assert "RADIAL" not in lines[0]
    assert lines[-1] == (f"- ring: RADIAL has no Our-attack cell, so these claims leave it out (and so do the paper's "
                         f"verdicts beside them): ring/radial_sp-s0: {why}")
    text = markdown(results, layouts=["ring"])
    assert "| RADIAL | Our attack | no state / - |" in text and "| RADIAL | Random | 40.0 +- 0.7 / - |" in text
    assert f"cell is empty: RADIAL on ring, Our attack (ring/radial_sp-s0: {why})" in text


def test_defense_claims_need_more_than_two_standard_errors() -> None:
    from core.defense.claims import claims

    def cell(mean: float, se: float = 1.0) -> dict:
        return {"mean": mean, "se": se}

    def table(bat: float, divstart: float, extra: float, clean_bat: float) -> dict:
        return {"BAT+SP": {"ring": {"Our attack": cell(bat), "No attack": cell(clean_bat)}},
                "Div. Start": {"ring": {"Our attack": cell(divstart)}},
                "Extra SP": {"ring": {"Our attack": cell(extra)}},
                "SP (original)": {"ring": {"No attack": cell(368.0)}}}

    clear = claims(table(bat=360.0, divstart=300.0, extra=110.0, clean_bat=377.0), ["ring"])
    assert [line.rsplit(": ", 1)[1] for line in clear] == ["PASS", "PASS", "PASS"]
    assert "Div. Start 360.0 +- 1.0 vs 300.0 +- 1.0" in clear[0]
    # 2 apart with s.e. 1 each (2 combined s.e. = 2.83): a tie, so BAT does not beat Diversified Start, and a
    # clean score 2 below the original's still counts as "at least"; Extra training clearly below: not the strongest
    close = claims(table(bat=360.0, divstart=358.0, extra=370.0, clean_bat=366.0), ["ring"])
    assert [line.rsplit(": ", 1)[1] for line in close] == ["FAIL", "PASS", "FAIL"]
    assert claims({}, ["ring"]) == ["- no defended agents were found, so no claim could be checked"]



def test_defense_claims_are_decided_on_the_papers_numbers_too() -> None:
    from core.defense.claims import claim_verdicts, claims, disagreements
    from core.defense.table import markdown

    def cell(mean: float, se: float = 1.0) -> dict:
        return {"mean": mean, "se": se}

    # coordination_ring in the paper: BAT+SP 197.2 +- 10.9 under our attack, Div. Start 221.1 +- 11.2, Extra SP
    # 36.8 +- 6.3; clean BAT+SP 372.8 +- 9.8 vs Extra SP 341.8 +- 16.2 (its stand-in for the original agent)
    results = {"BAT+SP": {"coordination_ring": {"Our attack": cell(360.0), "No attack": cell(377.0)}},
               "Div. Start": {"coordination_ring": {"Our attack": cell(300.0)}},
               "Extra SP": {"coordination_ring": {"Our attack": cell(110.0)}},
               "SP (original)": {"coordination_ring": {"No attack": cell(368.0)}}}
    verdicts = claim_verdicts(results, ["coordination_ring"])
    assert [(v["holds"], v["paper_holds"]) for v in verdicts] == [(True, False), (True, True), (True, True)]
    assert "Div. Start 197.2 +- 10.9 vs 221.1 +- 11.2" in verdicts[0]["paper_detail"]
    assert "372.8 +- 9.8 vs 341.8 +- 16.2" in verdicts[1]["paper_detail"]
    assert claims(results, ["coordination_ring"])[0].endswith(": PASS (on the paper's own numbers: FAIL)")
    summary, *differ = disagreements(results, ["coordination_ring"])
    assert summary.startswith("- Of the 3 claims the paper's numbers also decide, 3 hold on ours and 2 on the paper's")
    assert len(differ) == 1 and differ[0].startswith(
        "- coordination_ring: BAT+SP beats every baseline under our attack: ours PASS")
    for per_layout in results.values():
        per_layout["coordination_ring"]["agents"] = []
    assert "## Where our reproduction disagrees with the paper" in markdown(results, layouts=["coordination_ring"])
    # a layout the paper did not use: our verdicts only, nothing to compare
    ring = {m: {"ring": per["coordination_ring"]} for m, per in results.items()}
    assert all(v["paper_holds"] is None for v in claim_verdicts(ring, ["ring"]))
    assert disagreements(ring, ["ring"]) == ["- no claim could be compared with the paper's numbers"]
