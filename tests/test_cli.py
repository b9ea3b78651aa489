"""Subprocess smoke tests of the ``batlab`` command line: each command runs, prints what it claims, and bad input
exits with status 2 and a message naming the problem."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

COMMANDS = [
    [], ["layouts"], ["layouts", "list"], ["layouts", "show"], ["play"], ["bench"], ["bench", "sim"],
    ["bench", "train"], ["bench", "eval"], ["train"], ["train", "sp"], ["evaluate"], ["agents"], ["attack"],
    ["bench", "attack"], ["attack-report"], ["defend"], ["reproduce"], ["reproduce", "defense"], ["train", "fcp"],
    ["serve"], ["bench", "serve"], ["cross-play"], ["agents", "list"], ["agents", "import"], ["agents", "export"],
    ["export", "video"], ["export", "card"],
]


def batlab(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, timeout=300
    )
    if check and result.returncode != 0:
        raise AssertionError(f"batlab {' '.join(args)} failed ({result.returncode}):\n{result.stdout}\n{result.stderr}")
    return result


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c) or "root")
@pytest.mark.slow
def test_every_command_has_help(command: list[str]) -> None:
    out = batlab(*command, "--help").stdout
    assert "Usage" in out


def test_layouts_list_json() -> None:
    rows = json.loads(batlab("layouts", "list", "--json").stdout)
    assert [r["name"] for r in rows if r["paper"]] == [
        "coordination_ring", "cross", "double_rings", "double_counters", "matrix", "clear_divider",
    ]


@pytest.mark.slow
def test_layouts_show_units() -> None:
    out = batlab("layouts", "show", "coordination_ring", "--units").stdout
    assert "feasible unit perturbations: 20" in out
    assert '{"kind": "pot_onions", "x": 4, "y": 1, "count": 3}' in out


@pytest.mark.slow
def test_play_random_prints_frames() -> None:
    out = batlab("play", "--layout", "cross", "--policy", "random", "--steps", "30", "--every", "10").stdout
    assert out.count("--- step") == 3
    assert "final team score after 30 steps" in out


@pytest.mark.slow
def test_play_with_perturbation_file(tmp_path) -> None:
    path = tmp_path / "units.json"
    path.write_text(json.dumps([{"kind": "onion", "x": 2, "y": 2}, {"kind": "pot_onions", "x": 3, "y": 0, "count": 3}]))
    out = batlab("play", "--policy", "random", "--steps", "5", "--perturb", str(path)).stdout
    assert "applied 2 unit perturbation(s)" in out
    assert "P~20" in out


@pytest.mark.slow
def test_bad_input_exits_2_with_a_clear_message(tmp_path) -> None:
    result = batlab("play", "--layout", "nowhere", check=False)
    assert result.returncode == 2 and "unknown layout 'nowhere'" in result.stderr
    path = tmp_path / "units.json"
    path.write_text(json.dumps([{"kind": "onion", "x": 1, "y": 1}]))
    result = batlab("play", "--policy", "random", "--perturb", str(path), check=False)
    assert result.returncode == 2 and "is not a counter" in result.stderr
    result = batlab("bench", "sim", "--layout", "nowhere", check=False)
    assert result.returncode == 2 and "unknown layout" in result.stderr


@pytest.mark.slow
def test_bench_sim_json_reports_measurements(tmp_path) -> None:
    output = tmp_path / "bench.json"
    out = batlab(
        "bench", "sim", "--json", "--seconds", "0.2", "--layout", "cramped_room", "--batch", "1", "--batch", "16",
        "--output", str(output),
    ).stdout
    report = json.loads(out)
    assert json.loads(output.read_text()) == report
    ours = [m for m in report["measurements"] if m["implementation"] == "batlab"]
    assert {m["batch"] for m in ours} == {1, 16}
    assert all(m["steps_per_s"] > 0 and m["steps"] > 0 for m in report["measurements"])
    assert report["machine"]["cores"] >= 1


@pytest.mark.slow
def test_bench_train_and_eval_json(tmp_path) -> None:
    report = json.loads(batlab("bench", "train", "--json", "--layout", "cramped_room", "--updates", "1",
                               "--warmup", "0").stdout)
    assert report["env_steps"] == 3200 and report["env_steps_per_s"] > 0 and report["layout"] == "cramped_room"
    assert report["rollout_s_per_update"] > 0 and report["update_s_per_update"] > 0
    report = json.loads(batlab("bench", "train", "--json", "--layout", "cramped_room", "--updates", "1",
                               "--warmup", "0", "--jobs", "2", "--threads", "1").stdout)
    assert report["jobs"] == 2 and len(report["per_job"]) == 2 and report["machine"]["torch_threads"] == 1
    assert report["env_steps_per_s"] == sum(j["env_steps_per_s"] for j in report["per_job"]) > 0
    from core.training.bench import format_train

    text = format_train(report)  # what the command prints without --json
    assert "2 trainers at once with 1 torch threads each" in text and "env-steps/s in total" in text
    assert report["loss"] == "ppo"
    # RADIAL-PPO's loss hook goes through the same timed trainer, and pickles into the --jobs worker processes.
    report = json.loads(batlab("bench", "train", "--json", "--layout", "cramped_room", "--updates", "1",
                               "--warmup", "0", "--radial", "--jobs", "2", "--threads", "1").stdout)
    assert report["loss"] == "radial_loss" and report["jobs"] == 2 and report["env_steps_per_s"] > 0
    assert report["loss_settings"]["fixed_eps"] == pytest.approx(1 / 255)  # timed at full epsilon, not the schedule's 0
    output = tmp_path / "eval.json"
    report = json.loads(batlab("bench", "eval", "--json", "--layout", "cramped_room", "--games", "2", "--steps", "20",
                               "--repeats", "1", "--output", str(output)).stdout)
    assert json.loads(output.read_text()) == report
    assert report["games"] == 2 and report["steps"] == 20 and report["seconds_best"] > 0 and report["agent"] is None
    result = batlab("bench", "eval", "--agent", "cross/sp-s0", "--layout", "cross", check=False)
    assert result.returncode == 2 and "not both" in result.stderr
    result = batlab("bench", "eval", "--agent", "nowhere/sp-s0", check=False)
    assert result.returncode == 2 and "unknown agent" in result.stderr
    result = batlab("bench", "train", "--layout", "nowhere", check=False)
    assert result.returncode == 2 and "unknown layout" in result.stderr


@pytest.mark.slow
def test_play_scripted_delivers_soups() -> None:
    """The README's main job: the scripted pair scores on coordination_ring within 200 steps."""
    out = batlab("play", "--layout", "coordination_ring", "--policy", "scripted", "--steps", "200", "--every", "100").stdout
    final = [line for line in out.splitlines() if line.startswith("final team score")][0]
    assert int(final.rsplit(":", 1)[1]) >= 40


@pytest.mark.slow
def test_train_evaluate_agents_round_trip(tmp_path) -> None:
    """A tiny SP run writes a checkpoint with a sidecar; bad agent ids are refused with exit status 2."""
    out = batlab("train", "sp", "--layout", "cramped_room", "--steps", "40", "--num-envs", "2", "--epochs", "1",
                 "--minibatches", "2", "--out", str(tmp_path), "--run-dir", str(tmp_path / "run"),
                 "--eval-games", "2", "--eval-steps", "50").stdout
    assert "wrote" in out
    sidecar = json.loads((tmp_path / "cramped_room" / "sp-s0.json").read_text())
    assert sidecar["algorithm"] == "sp" and sidecar["steps"] == 2 * 100
    assert {"mean", "se", "protocol"} <= set(sidecar["evaluation"])
    tiny = ["--layout", "cramped_room", "--steps", "40", "--num-envs", "2", "--epochs", "1", "--minibatches", "2",
            "--out", str(tmp_path), "--eval-games", "2", "--eval-steps", "50"]
    out = batlab("train", "fcp", *tiny, "--partners", "cramped_room/sp-s0", "--run-dir", str(tmp_path / "fcp"),
                 "--self-play-share", "0.5", "--self-play-share-start", "1.0").stdout
    sidecar = json.loads((tmp_path / "cramped_room" / "fcp-s0.json").read_text())
    assert "wrote" in out and sidecar["algorithm"] == "fcp" and sidecar["steps"] == 2 * 100
    assert (sidecar["self_play_share_start"], sidecar["self_play_share_horizon"]) == (1.0, 3_000_000)
    for partners, message in ((" , ", "--partners needs at least one SP agent id"), ("nowhere/sp-s0", "nowhere")):
        result = batlab("train", "fcp", *tiny, "--seed", "1", "--partners", partners, check=False)
        assert result.returncode == 2 and message in result.stderr, result.stderr
    assert not (tmp_path / "cramped_room" / "fcp-s1.json").exists()
    result = batlab("evaluate", "--agent", "nowhere/sp-s0", check=False)
    assert result.returncode == 2 and "unknown agent" in result.stderr
    result = batlab("evaluate", "--agent", "not an id", check=False)
    assert result.returncode == 2 and "agent id must look like" in result.stderr


@pytest.mark.slow
def test_evaluate_cross_play_with_a_partner() -> None:
    payload = json.loads(batlab("evaluate", "--agent", "coordination_ring/fcp-s0", "--partner",
                                "coordination_ring/sp-s0", "--games", "2", "--steps", "30", "--json").stdout)
    assert payload["partner"] == "coordination_ring/sp-s0" and payload["games"] == 2
    for partner, message in (("cross/sp-s0", "plays 'cross'"), ("coordination_ring/sp-s9", "unknown agent")):
        result = batlab("evaluate", "--agent", "coordination_ring/fcp-s0", "--partner", partner, check=False)
        assert result.returncode == 2 and message in result.stderr, result.stderr
    pair = "coordination_ring/sp-s0,coordination_ring/fcp-s0"
    table = json.loads(batlab("cross-play", "--layout", "coordination_ring", "--agents", pair, "--games", "2",
                              "--steps", "30", "--json").stdout)
    assert sorted(table) == sorted(pair.split(","))
    cell = table["coordination_ring/sp-s0"]["coordination_ring/fcp-s0"]
    assert set(cell) == {"mean", "se"} and cell == table["coordination_ring/fcp-s0"]["coordination_ring/sp-s0"]
    for agents, message in (("cross/sp-s0", "plays 'cross', not 'coordination_ring'"), (" , ", "no agents to pair")):
        result = batlab("cross-play", "--layout", "coordination_ring", "--agents", agents, check=False)
        assert result.returncode == 2 and message in result.stderr, result.stderr


@pytest.mark.slow
def test_attack_writes_its_outputs_and_evaluate_reads_them(tmp_path) -> None:
    out = tmp_path / "attack"
    small = ["--trajectories", "2", "--trajectory-steps", "20", "--games", "2", "--steps", "20", "--k", "2",
             "--k-random", "2", "--search-games", "2", "--ground-truth-games", "2"]
    text = batlab("attack", "--agent", "coordination_ring/sp-s0", "--out", str(out), "--method", "all",
                  "--ground-truth", *small).stdout
    assert "first-order" in text and "Spearman" in text
    document = json.loads((out / "attack.json").read_text())
    assert set(document["methods"]) == {"first-order", "random", "random-f", "transfer", "search", "exact",
                                        "strongest"}
    assert all("j_exact" in u for u in document["units"])
    assert (out / "units.csv").read_text().startswith("kind,x,y,count,j,frequency,filtered,true_drop")
    assert 'src="plotly.min.js"' in (out / "heatmap.html").read_text()  # the library beside the page
    assert (out / "plotly.min.js").stat().st_size > 1_000_000
    assert not (out / "attack.json.tmp").exists()
    result = json.loads(batlab("evaluate", "--agent", "coordination_ring/sp-s0", "--states", str(out / "attack.json"),
                               "--method", "first-order", "--games", "2", "--steps", "20", "--json").stdout)
    assert result["states"] == 2 and result["games"] == 2
    for args, message in [
        (["--k", "0"], "k must be at least 1"),
        (["--budget", "0"], "budget must be at least 1"),
        (["--method", "magic"], "unknown method"),
        (["--layout", "cross"], "not the requested layout"),
        (["--layout", "nowhere"], "unknown layout"),
    ]:
        bad_out = tmp_path / "bad"
        result = batlab("attack", "--agent", "coordination_ring/sp-s0", "--out", str(bad_out), *small, *args,
                        check=False)
        assert result.returncode == 2 and message in result.stderr, (args, result.stderr)
        assert not bad_out.exists()
    result = batlab("evaluate", "--agent", "cross/sp-s0", "--states", str(out / "attack.json"), check=False)
    assert result.returncode == 2 and "is for layout 'coordination_ring'" in result.stderr
    report = tmp_path / "attack.md"
    batlab("attack-report", str(out / "attack.json"), "--out", str(report))
    row = next(line for line in report.read_text().splitlines() if line.startswith("| coordination_ring/sp-s0"))
    assert row.count("+-") == 7  # no attack and the six methods of Figure 4's table
    # The regenerate line names the documents by their glob when they are all of one folder's */attack.json.
    assert f"`batlab attack-report {out.parent}/*/attack.json --out {report}`" in report.read_text()
    figure = report.with_suffix(".html").read_text()  # Figure 4 beside the table, plotly.min.js beside it
    assert "coordination_ring SP" in figure and (report.parent / "plotly.min.js").exists()
    result = batlab("attack-report", str(report), check=False)
    assert result.returncode == 2 and "not a readable attack document" in result.stderr


@pytest.mark.slow
def test_defend_refuses_bad_input(tmp_path) -> None:
    for args, message in [
        (["magic", "--agent", "cross/sp-s0"], "unknown defense method"),
        (["bat", "--agent", "cross/sp-s0", "--temperature", "0"], "temperature T must be positive"),
        (["bat", "--agent", "cross/sp-s0", "--alpha", "-0.5"], "alpha must be non-negative"),
        (["bat", "--agent", "cross/sp-s0", "--attack-states", "0", "--random-states", "0"], "perturbed set is empty"),
        (["extra", "--agent", "nowhere/sp-s0"], "unknown agent"),
    ]:
        result = batlab("defend", *args, "--job-dir", str(tmp_path / "job"), "--out", str(tmp_path / "out"),
                        check=False)
        assert result.returncode == 2 and message in result.stderr, (args, result.stderr)
        assert not (tmp_path / "job").exists() and not (tmp_path / "out").exists()


@pytest.mark.slow
def test_reproduce_and_bench_serve_refuse_bad_input(tmp_path) -> None:
    result = batlab("reproduce", "--spec", "nowhere", "--work-dir", str(tmp_path), check=False)
    assert result.returncode == 2 and "no spec 'nowhere'" in result.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text('layouts = ["atlantis"]\n')
    result = batlab("reproduce", "--spec", str(bad), "--work-dir", str(tmp_path), check=False)
    assert result.returncode == 2 and "unknown layout 'atlantis'" in result.stderr
    result = batlab("reproduce", "--spec", "defense", "--workers", "0", "--work-dir", str(tmp_path), check=False)
    assert result.returncode == 2 and "--workers" in result.stderr
    result = batlab("bench", "serve", "--runs", "0", check=False)
    assert result.returncode == 2 and "at least 1" in result.stderr
    result = batlab("serve", "--port", "70000", check=False)
    assert result.returncode == 2 and "api_port" in result.stderr


@pytest.mark.slow
def test_reproduce_plans_nothing_new_on_the_shipped_checkpoints_and_rebuilds_table_one(tmp_path) -> None:
    from pathlib import Path

    queue = batlab("reproduce", "--spec", "queue", "--plan", "--work-dir", str(tmp_path)).stdout
    assert queue.rstrip().endswith("0 of 120 tasks would run")
    assert "reused  train:double_counters/fcp-s0" in queue and "reused  attack:cross/sp-s3" in queue
    assert "reused  defend:double_counters/radial_sp-s0" in queue
    measurements = Path("docs/results/defense-measurements.json")
    before = measurements.read_text()
    out = tmp_path / "report"
    batlab("reproduce", "defense", "--out", str(out), "--work-dir", str(tmp_path))  # the alias of --spec defense
    assert (out / "defense.md").read_text() == Path("docs/results/defense.md").read_text()
    assert sorted(p.name for p in out.iterdir()) == ["defense.html", "defense.md", "plotly.min.js"]  # no README
    assert measurements.read_text() == before  # nothing new was measured, so nothing was exported


# Configuration declared once: options generated from the config dataclasses (app/cli_config.py).

PPO_DEFAULTS = {  # dataclasses.asdict of the PPOConfig `batlab train sp` built before the options were generated
    "total_steps": 4_000_000, "num_envs": 32, "horizon": 400, "rollout_steps": 100, "epochs": 4, "minibatches": 4,
    "learning_rate": 5e-4, "anneal_lr": True, "gamma": 0.99, "gae_lambda": 0.95, "clip_coef": 0.2, "vf_coef": 0.5,
    "ent_coef_start": 0.01, "ent_coef_end": 0.01, "max_grad_norm": 0.5, "shaping_horizon": 3_000_000,
    "reward_scale": 1.0, "shaping_start": 1.0, "seed": 0, "device": "cpu", "bf16": False, "sparse_conv1": False,
    "checkpoint_every": 10, "snapshot_every": 0,
    "collapse_guard": True, "collapse_min_score": 40.0, "collapse_fraction": 0.2, "collapse_patience": 3,
    "collapse_max_rollbacks": 3,
}
ATTACK_DEFAULTS = {"budget": 3, "k": 10, "k_random": 40, "trajectories": 20, "trajectory_steps": 800, "p_freq": 0.05,
                   "eval_games": 100, "eval_steps": 800, "ground_truth_games": 100, "search_games": 30,
                   "search_beam": 1, "seed": 0,
                   # the strongest attack's, added after these were recorded, at their defaults
                   "strongest_pool": 12, "strongest_prior": "j", "strongest_screen": True, "strongest_games": 16,
                   "strongest_early_games": 8,
                   "strongest_beam": 4, "strongest_first_steps": 100, "strongest_keep": 0.5}
KICKSTART_DEFAULTS = {"temperature": 1.5, "alpha": 0.05, "beta": 1.0, "learning_rate": 1e-3, "epochs": 100,
                      "patience": None, "min_improvement": 0.0,  # issue 26's early stop, off as in the paper
                      "validation_fraction": 0.3, "batch_size": 1024, "trajectories": 20, "trajectory_steps": 800}
SP_OPTIONS = ["--layout", "cramped_room", "--steps", "40", "--num-envs", "2", "--epochs", "1", "--minibatches", "2",
              "--lr", "0.001", "--ent-start", "0.02", "--ent-end", "0.005", "--bf16", "--no-collapse-guard", "--seed",
              "3", "--shaping-horizon", "100"]
SP_CHANGES = {"total_steps": 40, "num_envs": 2, "epochs": 1, "minibatches": 2, "learning_rate": 0.001,
              "ent_coef_start": 0.02, "ent_coef_end": 0.005, "bf16": True, "collapse_guard": False, "seed": 3,
              "shaping_horizon": 100}
BUILT_BEFORE = [  # (command line, what it built before the options were generated), recorded from that code
    (["train", "sp"], PPO_DEFAULTS),
    (["train", "sp", *SP_OPTIONS], {**PPO_DEFAULTS, **SP_CHANGES}),
    (["train", "fcp", "--partners", "cross/sp-s0,cross/sp-s1"], PPO_DEFAULTS),
    (["train", "fcp", "--partners", "cross/sp-s0", "--layout", "cross", "--rollout-steps", "50", "--eval-games", "3"],
     {**PPO_DEFAULTS, "rollout_steps": 50}),
    (["attack", "--agent", "cross/sp-s0", "--out", "never"], ATTACK_DEFAULTS),
    (["attack", "--agent", "cross/sp-s0", "--out", "never", "--k", "2", "--budget", "2", "--games", "5", "--steps",
      "50", "--p-freq", "0.1", "--seed", "4", "--search-beam", "2"],
     {**ATTACK_DEFAULTS, "budget": 2, "k": 2, "eval_games": 5, "eval_steps": 50, "p_freq": 0.1, "seed": 4,
      "search_beam": 2}),
    (["defend", "bat", "--agent", "cross/sp-s0", "--recipe", "paper"],  # the default recipe: tests/test_bat_recipe.py
     {"method": "bat", "agent": "cross/sp-s0", "steps": 1_000_000, "attack_states": 5, "random_states": 5,
      "kickstart": KICKSTART_DEFAULTS, "attack": ATTACK_DEFAULTS, "ppo": {"bf16": False}, "eval_games": 100,
      "eval_steps": 800, "seed": 0}),
    (["defend", "divstart", "--agent", "cross/sp-s0", "--steps", "5000", "--temperature", "2.0", "--alpha", "0.1",
      "--epochs", "3", "--kickstart-lr", "0.01", "--bf16", "--eval-games", "7", "--seed", "2", "--attack-states", "3"],
     {"method": "divstart", "agent": "cross/sp-s0", "steps": 5000, "attack_states": 3, "random_states": 5,
      "kickstart": {**KICKSTART_DEFAULTS, "temperature": 2.0, "alpha": 0.1, "epochs": 3, "learning_rate": 0.01},
      "attack": ATTACK_DEFAULTS, "ppo": {"bf16": True}, "eval_games": 7, "eval_steps": 800, "seed": 2}),
]


class _Built(Exception):
    """Raised by the stand-ins of the trainers, the attack and the defense job with what the command built."""


@pytest.fixture
def built(monkeypatch):
    """Run a command in-process with its long work replaced: returns (asdict of the config, the other arguments)."""
    import dataclasses

    from typer.testing import CliRunner

    from app.cli import app

    def stand_in(*args, **kwargs):
        config = kwargs.pop("config", None) or next(a for a in args if dataclasses.is_dataclass(a))
        raise _Built(dataclasses.asdict(config), kwargs)

    for target in ("core.training.selfplay.train_selfplay", "core.training.fcp.train_fcp",
                   "core.attack.engine.run_attack", "core.defense.jobs.run"):
        monkeypatch.setattr(target, stand_in)

    def invoke(args: list[str]) -> tuple[dict, dict]:
        result = CliRunner().invoke(app, args)
        assert isinstance(result.exception, _Built), (args, result.output, result.exception)
        return result.exception.args

    return invoke


@pytest.mark.parametrize(("args", "expected"), BUILT_BEFORE, ids=lambda a: " ".join(a) if isinstance(a, list) else "")
def test_the_generated_options_build_todays_configs(built, args, expected) -> None:
    config, _ = built(args)
    assert config == expected


def test_train_passes_the_run_options_as_before(built) -> None:
    from core.agents.checkpoint import CHECKPOINT_ROOT

    _, options = built(["train", "fcp", "--partners", "cross/sp-s0", "--layout", "cross", "--eval-games", "3",
                        "--self-play-share", "0.5", "--resume"])
    assert options["out_dir"] == options["checkpoint_root"] == CHECKPOINT_ROOT and options["run_dir"] is None
    assert (options["eval_games"], options["eval_steps"], options["resume"]) == (3, 800, True)
    assert (options["partners"], options["self_play_share"], options["self_play_share_start"]) == (
        ["cross/sp-s0"], 0.5, None)
    # The generated name and today's alias set the same field.
    assert built(["train", "sp", "--learning-rate", "0.002"])[0] == built(["train", "sp", "--lr", "0.002"])[0]


def test_a_fields_docstring_is_its_help() -> None:
    import dataclasses

    import click
    import typer

    from app.cli import app
    from app.cli_config import field_docs
    from core.attack.engine import AttackConfig
    from core.defense.config import DefenseSpec, KickstartConfig
    from core.training.ppo import PPOConfig

    for cls in (PPOConfig, AttackConfig, KickstartConfig, DefenseSpec):
        assert set(field_docs(cls)) == {f.name for f in dataclasses.fields(cls)}, cls  # every field has one
    root = typer.main.get_command(app)
    context = click.Context(root)

    def option(path: list[str], name: str) -> click.Option:
        command = root
        for part in path:
            command = command.get_command(context, part)
        return next(p for p in command.params if name in p.opts)

    assert option(["train", "sp"], "--gae-lambda").help == "GAE lambda."
    assert option(["train", "fcp"], "--lr").help == field_docs(PPOConfig)["learning_rate"]
    snapshots = option(["train", "sp"], "--snapshot-every").help  # a docstring of two lines, joined into one
    assert snapshots == field_docs(PPOConfig)["snapshot_every"] and snapshots.startswith(
        "Also keep the policy weights every N updates, and at update 0, in run_dir/snapshots (0: never); FCP")
    assert option(["attack"], "--games").help == field_docs(AttackConfig)["eval_games"]
    assert option(["bench", "attack"], "--trajectory-steps").help == "Steps per recorded trajectory."
    assert option(["defend"], "--kickstart-lr").help == field_docs(KickstartConfig)["learning_rate"]
    assert option(["defend"], "--attack-states").help == field_docs(DefenseSpec)["attack_states"]
    text = subprocess.run([sys.executable, "-m", "app.cli", "attack", "--help"], capture_output=True, text=True,
                          env={**os.environ, "COLUMNS": "200"}, check=True).stdout
    assert "--search-beam" in text and field_docs(AttackConfig)["search_beam"] in text


@pytest.mark.slow
def test_a_bad_config_value_names_its_option_and_changes_nothing(tmp_path) -> None:
    out, run = tmp_path / "out", tmp_path / "run"
    for args, message in [
        (["train", "sp", "--lr", "0"], "error: --learning-rate 0.0: learning_rate must be positive, got 0.0"),
        (["train", "fcp", "--partners", "cross/sp-s0", "--rollout-steps", "33"],
         "error: --rollout-steps 33: rollout_steps must divide the horizon 400"),
        (["train", "sp", "--layout", "nowhere"], "error: --layout nowhere: unknown layout 'nowhere'"),
        (["train", "sp", "--minibatches", "7"], "error: --minibatches 7: num_envs * rollout_steps * 2 samples"),
        (["defend", "bat", "--agent", "cross/sp-s0", "--temperature", "0", "--job-dir", str(run)],
         "error: --kickstart-temperature 0.0: the temperature T must be positive"),
        (["defend", "bat", "--agent", "cross/sp-s0", "--job-dir", str(run), "--attack-states", "0", "--random-states",
          "0"], "error: --attack-states 0, --random-states 0: the perturbed set is empty"),
        (["attack", "--agent", "cross/sp-s0", "--k", "0"], "error: --k 0: k must be at least 1"),
        (["bench", "attack", "--games", "0"], "error: --eval-games 0: eval_games must be at least 1"),
    ]:
        where = ["--out", str(out)] if args[0] != "bench" else []
        where += ["--run-dir", str(run)] if args[0] == "train" else []
        result = batlab(*args, *where, check=False)
        assert result.returncode == 2 and message in result.stderr, (args, result.stderr)
        assert not out.exists() and not run.exists()
    result = batlab("train", "sp", "--ent-start", "-0.1", check=False)  # a range the CLI checks beyond validate()
    assert result.returncode == 2 and "--ent-start" in result.stderr


def test_the_adapter_carries_optional_tuple_and_bool_fields_and_refuses_other_types() -> None:
    import dataclasses

    import typer
    from typer.testing import CliRunner

    from app.cli_config import ConfigOptions, config_command

    @dataclasses.dataclass
    class Toy:
        sizes: tuple[int, ...] = (1, 2)
        """Sizes, repeatable."""
        limit: float | None = None
        """An optional limit."""
        fast: bool = False
        """Go fast."""
        name: str = "toy"
        """A name."""

        def validate(self) -> None:
            if self.limit is not None and self.limit < 0:
                raise ValueError(f"limit must be non-negative, got {self.limit}")

    seen = []
    toy = typer.Typer()

    @toy.command()
    @config_command(config=ConfigOptions(Toy, aliases={"fast": "--quick"}, defaults={"name": "mine"}))
    def run(*, config: Toy) -> None:
        seen.append(config)

    runner = CliRunner()
    assert runner.invoke(toy, []).exit_code == 0 and seen[-1] == Toy(name="mine")
    assert runner.invoke(toy, ["--sizes", "3", "--sizes", "4", "--limit", "0.5", "--no-quick"]).exit_code == 0
    assert seen[-1] == Toy(sizes=(3, 4), limit=0.5, fast=False, name="mine")
    assert runner.invoke(toy, ["--quick"]).exit_code == 0 and seen[-1].fast is True
    refused = runner.invoke(toy, ["--limit", "-1"])
    assert refused.exit_code == 2 and "--limit -1.0: limit must be non-negative" in refused.output and len(seen) == 3
    assert "(this command's default; Toy's is 'toy')" in runner.invoke(toy, ["--help"], env={"COLUMNS": "300"}).output

    @dataclasses.dataclass
    class Bad:
        table: dict[str, int] = dataclasses.field(default_factory=dict)

    with pytest.raises(TypeError, match="'Bad.table'.*cannot be a command-line option"):
        config_command(config=ConfigOptions(Bad))(lambda *, config: None)
    with pytest.raises(TypeError, match="no field"):
        config_command(config=ConfigOptions(Toy, exclude=("nothing",)))(lambda *, config: None)
    with pytest.raises(TypeError, match="no parameter"):
        config_command(settings=ConfigOptions(Toy))(lambda *, config: None)
