"""scripts/train_queue.py, the queue that runs the remaining compute, against a stand-in `batlab` that only logs."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

# The stand-in logs its arguments; `train` writes the checkpoint it was asked for at once and then goes on running
# (like the real trainer, which writes its sidecar and closes its logs after the weights: FCP and attack jobs waiting
# on it must wait for its end, not for the file), `defend radial` fails with status 3, and every job records when it
# ran, to check the overlap.
FAKE = """#!/usr/bin/env bash
echo "batlab $*"
cmd=$1 sub=$2
echo "$cmd $(date +%s.%N) start" >> "$TRACE"
if [ "$1" = train ]; then
  a=$2
  while [ $# -gt 0 ]; do case $1 in --layout) l=$2;; --seed) s=$2;; esac; shift; done
  mkdir -p "checkpoints/$l"; touch "checkpoints/$l/$a-s$s.safetensors"
fi
sleep ${SLEEP:-0.3}; echo "$cmd $(date +%s.%N) end" >> "$TRACE"
[ "$cmd" != defend ] || [ "$sub" != radial ] || exit 3
"""


def _repo(tmp_path: Path) -> tuple[Path, dict[str, str]]:
    root = tmp_path / "repo"
    shutil.copytree(REPO / "scripts", root / "scripts")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "batlab"
    fake.write_text(FAKE)
    fake.chmod(0o755)
    (root / "checkpoints" / "cross").mkdir(parents=True)
    for name in ("sp-s0", "bat_sp-s0"):
        for suffix in (".safetensors", ".json"):
            (root / "checkpoints" / "cross" / f"{name}{suffix}").touch()
    (root / "runs" / "matrix" / "sp-s1").mkdir(parents=True)
    (root / "runs" / "matrix" / "sp-s1" / "train_state.safetensors").touch()
    suite = ["first-order", "random", "random-f", "transfer", "search"]
    for name, methods in (("sp-s2", suite), ("sp-s0", suite[:4])):  # sp-s0's document predates the search attack
        folder = root / "docs" / "results" / "attacks" / f"cross__{name}"
        folder.mkdir(parents=True)
        (folder / "attack.json").write_text(json.dumps({"methods": {m: {} for m in methods}}))
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "TRACE": str(tmp_path / "trace")}
    return root, env


def _queue(root: Path, env: dict[str, str], queue: str, *options: str) -> subprocess.CompletedProcess:
    (root / "scripts" / "queue.txt").write_text(queue)
    return subprocess.run([sys.executable, str(root / "scripts" / "train_queue.py"), "--poll", "0.05", *options],
                          env=env, capture_output=True, text=True, timeout=60, check=False)


def test_queue_skips_done_work_resumes_runs_and_routes_each_job(tmp_path) -> None:
    root, env = _repo(tmp_path)
    (root / "scripts" / "attack_all.sh").write_text('#!/usr/bin/env bash\necho "attack $* $ATTACK_ARGS"\n')
    result = _queue(root, env, """
cross sp 0     # shipped
matrix sp 1
attack matrix/sp-s1   # waits for matrix/sp-s1
attack cross/sp-s2
attack cross/sp-s0    # redone: its document lacks a method of the suite
defend bat cross/sp-s0
defend radial matrix/sp-s0 --steps 4000000
measure cross/bat_sp-s0
measure matrix/radial_sp-s0
report-defense
""", "--threads", "1", "--bf16", "on")
    out = result.stdout
    assert result.returncode == 0, result.stderr
    assert "skip cross/sp-s0 (done)" in out and "skip attack cross/sp-s2 (done)" in out
    assert "skip defend bat cross/sp-s0 (done)" in out
    matrix = (root / "runs" / "matrix" / "sp-s1.log").read_text()
    assert "train sp --layout matrix --seed 1 --bf16 --threads 1 --ent-start 0.1 --ent-end 0.01 --resume" in matrix
    attacks = (root / "runs" / "attack_all.log").read_text()
    assert "attack matrix/sp-s1 --threads 1" in attacks and "attack cross/sp-s0 --threads 1" in attacks
    assert out.index("end matrix/sp-s1") < out.index("start attack matrix/sp-s1")
    # radial waits for matrix/sp-s0, which the list does not train; so the defense table waits too
    assert "not started defend radial matrix/sp-s0: missing checkpoints/matrix/sp-s0.safetensors" in out
    assert "not started report-defense" in out and "queue finished" in out
    measured = (root / "runs" / "defense" / "measure.log").read_text()  # Table I's cells of one agent, one thread
    out_file = root / "runs" / "defense" / "measured" / "cross__bat_sp-s0.md"
    assert f"reproduce defense --agent cross/bat_sp-s0 --out {out_file} --threads 1" in measured
    assert "not started measure matrix/radial_sp-s0: missing checkpoints/matrix/radial_sp-s0.json" in out


def test_queue_runs_two_jobs_at_once_and_fcp_waits_for_its_partners(tmp_path) -> None:
    root, env = _repo(tmp_path)
    result = _queue(root, env, """
attack cross/sp-s0    # its agent is shipped, but it waits for every agent the list trains on cross
cross fcp 0 0,2
cross sp 2
matrix sp 0
defend radial cross/sp-s0
defend extra cross/sp-s0
""", "--bf16", "off")
    out = result.stdout
    assert result.returncode == 0, result.stderr
    assert "trainers without bf16 autocast (--bf16 off)" in out
    assert "start defend extra cross/sp-s0 batlab defend extra --agent cross/sp-s0 --no-bf16 --threads 1" in out
    assert out.index("end cross/sp-s2") < out.index("start cross/fcp-s0")
    assert out.index("end cross/fcp-s0") < out.index("start attack cross/sp-s0")
    fcp = (root / "runs" / "cross" / "fcp-s0.log").read_text()
    assert "--self-play-share-start 1 --self-play-share 0.5" in fcp and "--partners cross/sp-s0,cross/sp-s2" in fcp
    assert "end defend radial cross/sp-s0 rc=3" in out  # a failed job is logged with its status, the queue goes on
    assert "start defend extra cross/sp-s0" in out
    events = sorted((float(t), kind) for _, t, kind in (line.split() for line in (tmp_path / "trace").open()))
    depth = peak = 0
    for _, kind in events:
        depth += 1 if kind == "start" else -1
        peak = max(peak, depth)
    assert peak == 2  # --workers defaults to 2, and never more


def test_queue_runs_a_reproduce_job_alone_with_every_core(tmp_path) -> None:
    root, env = _repo(tmp_path)
    result = _queue(root, env, "cross sp 2\nreproduce laptop\nmatrix sp 0\nmatrix sp 1\n")
    out = result.stdout
    assert result.returncode == 0, result.stderr
    assert out.index("end cross/sp-s2") < out.index("start reproduce laptop") < out.index("end reproduce laptop")
    assert out.index("end reproduce laptop") < out.index("start matrix/sp-s0")
    log = (root / "runs" / "experiments" / "laptop.log").read_text()
    assert f"reproduce --spec laptop --workers {os.cpu_count()} --threads 1" in log


def test_a_restarted_queue_adopts_the_jobs_still_running(tmp_path) -> None:
    root, env = _repo(tmp_path)
    job = subprocess.Popen([str(tmp_path / "bin" / "batlab"), "train", "sp", "--layout", "cross", "--seed", "2"],
                           cwd=root, env={**env, "SLEEP": "1.5"}, stdout=subprocess.DEVNULL)
    (root / "runs" / "queue").mkdir(parents=True)
    (root / "runs" / "queue" / "cross__sp-s2.pid").write_text(f"{job.pid}\n")
    (root / "runs" / "queue" / "matrix__sp-s0.pid").write_text("999999999\n")  # stale: no such process
    result = _queue(root, env, "matrix sp 1\ncross sp 2\nmatrix sp 0\n", "--workers", "1")
    job.wait()
    out = result.stdout
    assert result.returncode == 0, result.stderr
    assert f"adopt cross/sp-s2 (pid {job.pid}" in out and "start cross/sp-s2" not in out
    assert "end cross/sp-s2 rc=?" in out and "start matrix/sp-s0" in out
    # the adopted job holds the only worker, though the list names it after matrix/sp-s1
    assert out.index("end cross/sp-s2") < out.index("start matrix/sp-s1")
    assert not any((root / "runs" / "queue").iterdir())  # every pid file removed when its job ended


def test_queue_refuses_bad_lists_and_a_missing_batlab(tmp_path) -> None:
    root, env = _repo(tmp_path)
    result = _queue(root, env, "cross sp zero\n")
    assert result.returncode == 2 and "queue line 1 (cross sp zero)" in result.stderr
    result = _queue(root, env, "defend bat crosssp-s0\n")
    assert result.returncode == 2 and "agent id must look like" in result.stderr
    result = _queue(root, {**env, "PATH": "/usr/bin:/bin"}, "cross sp 0\n")
    assert result.returncode == 2 and "batlab is not on PATH" in result.stderr


def test_agent_rows_prints_a_shipped_agents_rows_and_refuses_unknown_ones() -> None:
    script = str(REPO / "scripts" / "agent_rows.py")
    out = subprocess.run([sys.executable, script, "coordination_ring/sp-s0"], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    sidecar = json.loads((REPO / "checkpoints" / "coordination_ring" / "sp-s0.json").read_text())
    score = f"**{sidecar['evaluation']['mean']:.1f} +- {sidecar['evaluation']['se']:.1f}**"
    assert out[0].startswith("| coordination_ring/sp-s0 | PPO self-play |") and score in out[0]
    assert out[0].endswith("| 342 |")  # the paper's Extra SP, no attack (341.8)
    names = [row.split(" | ")[0] for row in out[1:]]
    assert names == ["| coordination_ring/sp-s0-init", "| coordination_ring/sp-s0-mid"]
    fcp = subprocess.run([sys.executable, script, "coordination_ring/fcp-s0"], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert len(fcp) == 2 and "| FCP, partners sp-s0 / sp-s1 / sp-s3 (init, mid, final), 0.25 of the games" in fcp[0]
    assert fcp[1].startswith("cross-play with the final partners (100 games x 800 steps, cross-play")
    assert "sp-s3" in fcp[1]
    assert fcp[0].endswith("| 366 |")  # the paper's Extra FCP, no attack
    result = subprocess.run([sys.executable, script, "nowhere/sp-s0"], capture_output=True, text=True, check=False)
    assert result.returncode == 2 and "no shipped agent 'nowhere/sp-s0'" in result.stderr


def test_agent_rows_prints_a_defended_agents_row(tmp_path) -> None:
    root = tmp_path / "agents"
    (root / "coordination_ring").mkdir(parents=True)
    shutil.copy(REPO / "checkpoints" / "coordination_ring" / "sp-s0.json", root / "coordination_ring")
    spec = {"attack_states": 5, "random_states": 5, "ppo": {},
            "kickstart": {"epochs": 100, "trajectories": 20, "trajectory_steps": 800}}
    sidecar = {"defense": "bat", "parent": "coordination_ring/sp-s0", "defense_spec": spec, "steps": 1_001_600,
               "kickstart": {"best_epoch": 61}, "collapse_rollbacks": 1,
               "defense_seconds": {"perturbed_set_s": 2.6, "kickstart_s": 231.9, "finetune_s": 869.1},
               "hardware": "Intel(R) Xeon(R) Processor @ 2.60GHz, 1 torch threads, cpu",
               "training_args": {"bf16": False}, "evaluation": {"mean": 350.04, "se": 1.26}}
    (root / "coordination_ring" / "bat_sp-s0.json").write_text(json.dumps(sidecar))
    (bat,) = subprocess.run([sys.executable, str(REPO / "scripts" / "agent_rows.py"), "coordination_ring/bat_sp-s0",
                             "--root", str(root)], capture_output=True, text=True, check=True).stdout.splitlines()
    assert bat == (
        "| coordination_ring/bat_sp-s0 | coordination_ring/sp-s0 (368.0 +- 1.0) | BAT: perturbed set of 5 first-order"
        " + 5 random states; kick-start 100 epochs on 20 x 800-step trajectories (best validation epoch 61); PPO"
        " fine-tune 1,001,600 env steps on the clean + perturbed start mixture; the collapse guard rolled the"
        " fine-tune back 1 time | perturbed set 3 s + kick-start 232 s + PPO 869 s (1 torch thread) | this 2-core"
        " CPU machine (no GPU; Intel(R) Xeon(R) Processor @ 2.60GHz), float32 | **350.0 +- 1.3** |")
    # RADIAL: the row says whether the collapse guard was on (it is off for RADIAL since the matrix run it stopped).
    for guard, rollbacks, says in ((False, 0, "; no collapse guard |"),
                                   (True, 0, "; collapse guard on, never triggered (the same run as without it) |")):
        radial = {**sidecar, "defense": "radial", "collapse_rollbacks": rollbacks, "steps": 4_000_000,
                  "training_args": {"bf16": False, "collapse_guard": guard}}
        (root / "coordination_ring" / "radial_sp-s0.json").write_text(json.dumps(radial))
        (row,) = subprocess.run([sys.executable, str(REPO / "scripts" / "agent_rows.py"),
                                 "coordination_ring/radial_sp-s0", "--root", str(root)], capture_output=True,
                                text=True, check=True).stdout.splitlines()
        assert "RADIAL-PPO from scratch in self-play: 4,000,000 env steps, kappa 0.5" in row and says in row, row


def test_fcp_cross_play_refuses_agents_without_a_partner_pool() -> None:
    script = str(REPO / "scripts" / "fcp_cross_play.py")
    before = (REPO / "checkpoints" / "coordination_ring" / "sp-s0.json").read_text()
    for agent, message in (("coordination_ring/sp-s0", "is not an FCP agent"), ("nowhere/fcp-s0", "unknown agent")):
        result = subprocess.run([sys.executable, script, agent], capture_output=True, text=True, check=False)
        assert result.returncode == 2 and message in result.stderr, result.stderr
    assert (REPO / "checkpoints" / "coordination_ring" / "sp-s0.json").read_text() == before


def test_bf16_is_chosen_by_the_cpus_native_support(tmp_path) -> None:
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        from train_queue import native_bf16
    finally:
        sys.path.remove(str(REPO / "scripts"))
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_bf16 avx512_vnni\n")
    assert native_bf16(cpuinfo) == (True, "the CPU has avx512_bf16")
    cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_vnni\n")
    assert native_bf16(cpuinfo) == (False, "the CPU has no avx512_bf16 or amx_bf16")
    assert native_bf16(tmp_path / "missing") == (False, f"no CPU flags in {tmp_path / 'missing'}")


def test_radial_course_summarises_a_run_window_by_window_and_refuses_a_damaged_log(tmp_path) -> None:
    job = tmp_path / "cross__radial_sp-s0"
    (job / "finetune").mkdir(parents=True)

    def record(update: int, score: float, eps: float) -> str:
        return json.dumps({"update": update, "global_step": update * 100, "total_steps": 400,
                           "charts/episode_score": score, "charts/radial_eps": eps, "losses/entropy": 1.5,
                           "losses/radial_logit_width": eps * 10, "charts/shaping_factor": 1.0})

    lines = [record(1, float("nan"), 0.0), record(2, 4.0, 0.0), record(3, 8.0, 1e-3), record(4, 0.0, 2e-3)]
    (job / "finetune" / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    out = tmp_path / "course.md"
    script = str(REPO / "scripts" / "radial_course.py")
    printed = subprocess.run([sys.executable, script, str(job), "--window", "200", "--out", str(out)],
                             capture_output=True, text=True, check=True).stdout
    assert "4 updates logged, 0.0M of 0.0M steps; training score above 0 in 2 of them." in printed
    rows = [line for line in printed.splitlines() if line.startswith("| 0.0M")]
    assert rows == ["| 0.0M-0.0M | 0.0e+00 | 4.0 | 4.0 | 1.50 | 0 | 1.00 |",  # updates 1-2 (the NaN skipped)
                    "| 0.0M-0.0M | 2.0e-03 | 4.0 | 8.0 | 1.50 | 0.015 | 1.00 |"]  # updates 3-4
    assert out.read_text().endswith(printed) and out.with_suffix(".html").is_file()
    for args, message in (([str(job), "--window", "0"], "--window must be at least 1"),
                          ([str(tmp_path)], "has no training log")):
        result = subprocess.run([sys.executable, script, *args], capture_output=True, text=True, check=False)
        assert result.returncode == 2 and message in result.stderr, result.stderr
    for damaged, message in ((lines[0] + "\n{not json\n", "metrics.jsonl:2: not a JSON record"),
                             ("\n".join(lines[:3] + lines[2:]), "metrics.jsonl:4: update 3 after update 3")):
        (job / "finetune" / "metrics.jsonl").write_text(damaged)
        result = subprocess.run([sys.executable, script, str(job)], capture_output=True, text=True, check=False)
        assert result.returncode == 2 and message in result.stderr, result.stderr
