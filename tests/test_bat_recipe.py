"""BAT's recipes (issue 26): the sparse first convolution with its gradient, the kick-start's early stop, the fast
recipe beside the paper's, and the paper's as the default of `batlab defend bat` and the dashboard's BAT job (the
ablation found no cheaper recipe that keeps 90% of its score under attack: docs/results/bat-ablation.md)."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import pytest
import torch

from core.agents.network import ActorCritic, NetworkConfig
from core.agents.registry import load_agent
from core.defense.config import BAT_RECIPES, DEFAULT_BAT_RECIPE, DefenseSpec, KickstartConfig, bat_recipe
from core.training.config import FAST_UPDATES
from core.defense.kickstart import early_stop_epoch, finished_kickstart, kickstart, kickstart_dataset
from core.sim.layouts import load_layout
from core.sim.perturb import UnitPerturbation


@pytest.mark.parametrize(("height", "width"), [(5, 5), (4, 6)])
def test_the_sparse_first_convolution_with_its_gradient_equals_the_convolution(height: int, width: int) -> None:
    torch.manual_seed(height + width)
    model = ActorCritic(NetworkConfig(height, width))
    obs = (torch.rand(48, 26, height, width) < 0.05).to(torch.uint8) * torch.randint(1, 9, (48, 26, height, width),
                                                                                   dtype=torch.uint8)
    obs[5] = 0  # an observation with no non-zero entry
    target = torch.randn(48, 6)
    grads = []
    for sparse in (True, False):
        model.zero_grad()
        logits, value = model(obs, sparse_grad=True) if sparse else model(obs.float())
        ((logits - target).square().sum() + value.square().sum()).backward()  # smooth: no subgradient ties
        grads.append({name: p.grad.clone() for name, p in model.named_parameters()})
    for name, grad in grads[0].items():
        assert torch.allclose(grad, grads[1][name], atol=1e-4, rtol=1e-4), name
    assert grads[0]["conv1.weight"].abs().sum() > 0  # the gradient reached the first kernel


def _history(losses: list[float]) -> list[dict]:
    return [{"epoch": e, "val_loss": v} for e, v in enumerate(losses)]


def test_early_stop_epoch_counts_epochs_without_a_large_enough_improvement() -> None:
    noisy = _history([10.0, 5.0, 6.0, 4.99, 7.0, 8.0, 1.0])
    assert early_stop_epoch(noisy, KickstartConfig()) is None  # the paper: every epoch
    assert early_stop_epoch(noisy, KickstartConfig(patience=3)) is None  # 4.99 at epoch 3 was a new best
    assert early_stop_epoch(noisy, KickstartConfig(patience=2)) == 5  # epochs 4 and 5 brought nothing
    # With a 1% threshold 4.99 is no improvement on 5.0: epochs 2, 3, 4 bring nothing, and it stops after epoch 4.
    assert early_stop_epoch(noisy, KickstartConfig(patience=3, min_improvement=0.01)) == 4
    assert early_stop_epoch(_history([10.0, 9.0, 8.0]), KickstartConfig(patience=1)) is None
    for bad, message in (({"patience": 0}, "patience must be at least 1"),
                         ({"min_improvement": 1.0}, r"min_improvement must be in \[0, 1\)")):
        with pytest.raises(ValueError, match=message):
            KickstartConfig(**bad).validate()


def test_the_kickstart_stops_early_keeps_its_best_epoch_and_a_resume_reads_it_back(tmp_path) -> None:
    teacher, _ = load_agent("coordination_ring/sp-s0")
    ring = load_layout("coordination_ring")
    perturbed = [[UnitPerturbation("onion", 1, 0)], [UnitPerturbation("pot_onions", 3, 0, 2)]]
    # A 99% threshold: no epoch counts as an improvement, so one epoch of patience stops it after epoch 1 of 6.
    config = KickstartConfig(trajectories=4, trajectory_steps=60, epochs=6, batch_size=256, patience=1,
                             min_improvement=0.99)
    data = kickstart_dataset(teacher, ring, perturbed, config, seed=0)
    events: list[dict] = []
    student, summary = kickstart(teacher, data, config, seed=0, state_dir=tmp_path, progress=events.append)
    assert [e["epoch"] for e in events] == [1]
    assert summary["early_stopped"] and summary["epochs_run"] == 1 and summary["epochs"] == 6
    assert summary["best_val_loss"] == min(r["val_loss"] for r in summary["history"])  # the best epoch is kept
    read_back = finished_kickstart(tmp_path, config, teacher)  # finished: a resumed job does not run it again
    assert read_back is not None and read_back[1]["early_stopped"]
    for a, b in zip(read_back[0].state_dict().values(), student.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert finished_kickstart(tmp_path, replace(config, patience=None), teacher) is None  # the paper's: 5 more epochs
    again: list[dict] = []
    kickstart(teacher, data, config, seed=0, state_dir=tmp_path, progress=again.append)
    assert again == []  # a resumed early-stopped kick-start runs no epoch


def test_recipes_fill_in_what_is_not_given_and_only_for_bat() -> None:
    fast, paper = bat_recipe(None), bat_recipe("paper")
    assert fast is BAT_RECIPES[DEFAULT_BAT_RECIPE] and fast.name == "fast"  # docs/results/bat-ablation.md
    assert fast.steps == paper.steps == 1_000_000 and fast.kickstart["patience"] is not None
    assert fast.ppo == FAST_UPDATES and paper.ppo == {}
    assert paper.kickstart["patience"] is None and paper.kickstart["epochs"] == 100  # Table I's BAT agents
    spec = DefenseSpec(method="bat", agent="cross/sp-s0", steps=5000, kickstart=KickstartConfig(epochs=3),
                       ppo={"epochs": 3})
    applied = fast.applied(spec, keep={"steps"})
    assert applied.steps == 5000 and applied.kickstart.epochs == fast.kickstart["epochs"]
    assert applied.kickstart.patience == fast.kickstart["patience"]
    assert applied.ppo == {**FAST_UPDATES, "epochs": 3}  # a PPO setting given explicitly wins
    assert fast.applied(spec, keep={"kickstart.epochs"}).kickstart.epochs == 3
    assert paper.applied(spec).kickstart == KickstartConfig() and paper.applied(spec).ppo == {"epochs": 3}
    filled = fast.filled({"method": "bat", "agent": "cross/sp-s0", "steps": None, "kickstart": {"epochs": 2},
                          "ppo": {"minibatches": 4}})
    assert filled["recipe"] == "fast" and filled["steps"] == fast.steps
    assert filled["kickstart"] == {**fast.kickstart, "epochs": 2}
    assert filled["ppo"] == {**FAST_UPDATES, "minibatches": 4}
    with pytest.raises(ValueError, match="recipes are BAT's"):
        fast.applied(replace(spec, method="extra"))
    with pytest.raises(ValueError, match="unknown BAT recipe 'quick'"):
        bat_recipe("quick")


def _built(monkeypatch, args: list[str]):
    from typer.testing import CliRunner

    from app.cli import app

    class Built(Exception):
        pass

    def stand_in(spec, *args, **kwargs):
        raise Built(spec)

    monkeypatch.setattr("core.defense.jobs.run", stand_in)
    result = CliRunner().invoke(app, args)
    return result.exception.args[0] if isinstance(result.exception, Built) else result


def test_defend_bat_defaults_to_the_fast_recipe_and_names_the_paper_one(monkeypatch) -> None:
    fast, paper = BAT_RECIPES["fast"], BAT_RECIPES["paper"]
    spec = _built(monkeypatch, ["defend", "bat", "--agent", "cross/sp-s0"])
    assert spec.steps == fast.steps and spec.kickstart == KickstartConfig(**fast.kickstart)
    assert FAST_UPDATES.items() <= spec.ppo.items()
    spec = _built(monkeypatch, ["defend", "bat", "--agent", "cross/sp-s0", "--recipe", "paper"])
    assert spec.steps == paper.steps and spec.kickstart == KickstartConfig()
    assert not set(FAST_UPDATES) & set(spec.ppo)
    spec = _built(monkeypatch, ["defend", "bat", "--agent", "cross/sp-s0", "--recipe", "fast", "--steps", "7000",
                                "--epochs", "9"])
    assert spec.steps == 7000 and spec.kickstart.epochs == 9 and spec.kickstart.patience == fast.kickstart["patience"]
    spec = _built(monkeypatch, ["defend", "extra", "--agent", "cross/sp-s0"])
    assert spec.steps == 1_000_000  # the baselines are untouched
    refused = _built(monkeypatch, ["defend", "extra", "--agent", "cross/sp-s0", "--recipe", "fast"])
    assert refused.exit_code == 2 and "--recipe is BAT's" in refused.output
    refused = _built(monkeypatch, ["defend", "bat", "--agent", "cross/sp-s0", "--recipe", "quick"])
    assert refused.exit_code == 2 and "unknown BAT recipe" in refused.output


def test_the_dashboard_bat_job_stores_the_default_recipe(tmp_path) -> None:
    from fastapi.testclient import TestClient

    from app.jobs import JobManager
    from app.main import create_app
    from app.service import AppService
    from app.settings import Settings

    settings = Settings(data_dir=tmp_path, start_viser=False)
    service = AppService(settings)
    JobManager(service, start=False)  # stored, not run
    default, paper = BAT_RECIPES[DEFAULT_BAT_RECIPE], BAT_RECIPES["paper"]
    with TestClient(create_app(settings, service=service)) as client:
        job = client.post("/api/jobs", json={"method": "bat", "agent": "coordination_ring/sp-s0"}).json()
        assert job["spec"]["recipe"] == default.name == "fast" and job["spec"]["steps"] == default.steps
        assert job["spec"]["kickstart"] == default.kickstart and job["spec"]["ppo"] == default.ppo
        table = client.post("/api/jobs", json={"method": "bat", "agent": "coordination_ring/sp-s0",
                                               "recipe": "paper", "kickstart": {"epochs": 3}}).json()
        assert table["spec"]["steps"] == paper.steps and table["spec"]["kickstart"]["epochs"] == 3
        assert table["spec"]["kickstart"]["patience"] is None and table["spec"]["ppo"] == {}
        extra = client.post("/api/jobs", json={"method": "extra", "agent": "coordination_ring/sp-s0"}).json()
        assert extra["spec"]["steps"] == 1_000_000 and "recipe" not in extra["spec"]
        for body, message in (({"method": "extra", "recipe": "fast"}, "recipes are BAT's"),
                              ({"method": "bat", "recipe": "quick"}, "unknown BAT recipe")):
            response = client.post("/api/jobs", json={"agent": "coordination_ring/sp-s0", **body})
            assert response.status_code == 400 and message in response.json()["detail"]


@pytest.mark.slow
def test_bench_bat_reports_both_kickstart_paths_and_both_recipes() -> None:
    out = subprocess.run([sys.executable, "-m", "app.cli", "bench", "bat", "--json", "--trajectory-steps", "30",
                          "--eval-steps", "10", "--epochs", "1", "--repeats", "1", "--updates", "1", "--warmup", "0",
                          "--max-epochs", "2"], capture_output=True, text=True, check=True)
    report = json.loads(out.stdout)
    assert report["fast_kickstart"]["epochs_run"] <= 2
    for clock in ("wall", "cpu"):
        epoch = report["kickstart_epoch"][clock]
        assert epoch["old_conv2d_s_per_epoch"] > 0 and epoch["new_sparse_s_per_epoch"] > 0
        recipes = report[clock]["recipes"]
        assert set(recipes) == set(BAT_RECIPES)
        paper, fast = recipes["paper"], recipes["fast"]
        assert paper["steps"] == 1_000_000 and paper["finetune_s"] > fast["finetune_s"] > 0
        assert paper["projected_job_s"] > paper["kickstart_s"] + paper["finetune_s"]  # plus the set and evaluation
