"""Subprocess smoke tests of the ``batlab`` command line: each command runs, prints what it claims, and bad input
exits with status 2 and a message naming the problem."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

COMMANDS = [
    [], ["layouts"], ["layouts", "list"], ["layouts", "show"], ["play"], ["bench"], ["bench", "sim"],
    ["bench", "train"], ["bench", "eval"], ["train"], ["train", "sp"], ["evaluate"], ["agents"], ["attack"],
    ["bench", "attack"], ["attack-report"], ["defend"], ["reproduce"], ["reproduce", "defense"], ["train", "fcp"],
    ["serve"], ["bench", "serve"], ["cross-play"],
]


def batlab(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, timeout=300
    )
    if check and result.returncode != 0:
        raise AssertionError(f"batlab {' '.join(args)} failed ({result.returncode}):\n{result.stdout}\n{result.stderr}")
    return result


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c) or "root")
def test_every_command_has_help(command: list[str]) -> None:
    out = batlab(*command, "--help").stdout
    assert "Usage" in out


def test_layouts_list_json() -> None:
    rows = json.loads(batlab("layouts", "list", "--json").stdout)
    assert [r["name"] for r in rows if r["paper"]] == [
        "coordination_ring", "cross", "double_rings", "double_counters", "matrix", "clear_divider",
    ]


def test_layouts_show_units() -> None:
    out = batlab("layouts", "show", "coordination_ring", "--units").stdout
    assert "feasible unit perturbations: 20" in out
    assert '{"kind": "pot_onions", "x": 4, "y": 1, "count": 3}' in out


def test_play_random_prints_frames() -> None:
    out = batlab("play", "--layout", "cross", "--policy", "random", "--steps", "30", "--every", "10").stdout
    assert out.count("--- step") == 3
    assert "final team score after 30 steps" in out


def test_play_with_perturbation_file(tmp_path) -> None:
    path = tmp_path / "units.json"
    path.write_text(json.dumps([{"kind": "onion", "x": 2, "y": 2}, {"kind": "pot_onions", "x": 3, "y": 0, "count": 3}]))
    out = batlab("play", "--policy", "random", "--steps", "5", "--perturb", str(path)).stdout
    assert "applied 2 unit perturbation(s)" in out
    assert "P~20" in out


def test_bad_input_exits_2_with_a_clear_message(tmp_path) -> None:
    result = batlab("play", "--layout", "nowhere", check=False)
    assert result.returncode == 2 and "unknown layout 'nowhere'" in result.stderr
    path = tmp_path / "units.json"
    path.write_text(json.dumps([{"kind": "onion", "x": 1, "y": 1}]))
    result = batlab("play", "--policy", "random", "--perturb", str(path), check=False)
    assert result.returncode == 2 and "is not a counter" in result.stderr
    result = batlab("bench", "sim", "--layout", "nowhere", check=False)
    assert result.returncode == 2 and "unknown layout" in result.stderr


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


def test_bench_train_and_eval_json(tmp_path) -> None:
    report = json.loads(batlab("bench", "train", "--json", "--layout", "cramped_room", "--updates", "1",
                               "--warmup", "0").stdout)
    assert report["env_steps"] == 3200 and report["env_steps_per_s"] > 0 and report["layout"] == "cramped_room"
    assert report["rollout_s_per_update"] > 0 and report["update_s_per_update"] > 0
    report = json.loads(batlab("bench", "train", "--json", "--layout", "cramped_room", "--updates", "1",
                               "--warmup", "0", "--jobs", "2", "--threads", "1").stdout)
    assert report["jobs"] == 2 and len(report["per_job"]) == 2 and report["machine"]["torch_threads"] == 1
    assert report["env_steps_per_s"] == sum(j["env_steps_per_s"] for j in report["per_job"]) > 0
    text = batlab("bench", "train", "--layout", "cramped_room", "--updates", "1", "--warmup", "0", "--jobs", "2",
                  "--threads", "1").stdout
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


def test_play_scripted_delivers_soups() -> None:
    """The README's main job: the scripted pair scores on coordination_ring within 200 steps."""
    out = batlab("play", "--layout", "coordination_ring", "--policy", "scripted", "--steps", "200", "--every", "100").stdout
    final = [line for line in out.splitlines() if line.startswith("final team score")][0]
    assert int(final.rsplit(":", 1)[1]) >= 40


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


def test_attack_writes_its_outputs_and_evaluate_reads_them(tmp_path) -> None:
    out = tmp_path / "attack"
    small = ["--trajectories", "2", "--trajectory-steps", "20", "--games", "2", "--steps", "20", "--k", "2",
             "--k-random", "2", "--search-games", "2", "--ground-truth-games", "2"]
    text = batlab("attack", "--agent", "coordination_ring/sp-s0", "--out", str(out), "--method", "all",
                  "--ground-truth", *small).stdout
    assert "first-order" in text and "Spearman" in text
    document = json.loads((out / "attack.json").read_text())
    assert set(document["methods"]) == {"first-order", "random", "random-f", "transfer", "search", "exact"}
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
    assert row.count("+-") == 7  # no attack and the six methods
    # The regenerate line names the documents by their glob when they are all of one folder's */attack.json.
    assert f"`batlab attack-report {out.parent}/*/attack.json --out {report}`" in report.read_text()
    figure = report.with_suffix(".html").read_text()  # Figure 4 beside the table, plotly.min.js beside it
    assert "coordination_ring SP" in figure and (report.parent / "plotly.min.js").exists()
    result = batlab("attack-report", str(report), check=False)
    assert result.returncode == 2 and "not a readable attack document" in result.stderr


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
