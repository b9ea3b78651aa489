"""scripts/train_queue.sh, the queue that runs the remaining compute, against a stand-in `batlab` that only logs."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def _queue(tmp_path: Path, queue: str) -> tuple[str, Path]:
    root = tmp_path / "repo"
    shutil.copytree(REPO / "scripts", root / "scripts")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "batlab"
    fake.write_text('#!/usr/bin/env bash\necho "batlab $*"\n[ "$1" != defend ] || [ "$2" != radial ] || exit 3\n')
    fake.chmod(0o755)
    (root / "checkpoints" / "cross").mkdir(parents=True)
    (root / "checkpoints" / "cross" / "sp-s0.safetensors").touch()
    (root / "checkpoints" / "cross" / "bat_sp-s0.safetensors").touch()
    (root / "runs" / "matrix" / "sp-s1").mkdir(parents=True)
    (root / "runs" / "matrix" / "sp-s1" / "train_state.safetensors").touch()
    (root / "docs" / "results" / "attacks" / "cross__sp-s2").mkdir(parents=True)
    (root / "docs" / "results" / "attacks" / "cross__sp-s2" / "attack.json").touch()
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "QUEUE": queue}
    result = subprocess.run(["bash", str(root / "scripts" / "train_queue.sh")], env=env, capture_output=True,
                            text=True, timeout=60, check=True)
    return result.stdout, root


def test_queue_skips_done_work_resumes_runs_and_routes_each_job(tmp_path) -> None:
    out, root = _queue(tmp_path, """
cross sp 0
matrix sp 1
coordination_ring fcp 0 0,1,3
attack cross/sp-s2
defend bat cross/sp-s0
defend radial matrix/sp-s0 --steps 4000000
report-defense
""")
    assert "skip cross/sp-s0 (shipped)" in out and "skip attack cross/sp-s2 (done)" in out
    assert "skip bat cross/sp-s0 (shipped)" in out
    matrix = (root / "runs" / "matrix" / "sp-s1.log").read_text()
    assert "train sp --layout matrix --seed 1 --bf16 --ent-start 0.1 --ent-end 0.01 --resume" in matrix
    fcp = (root / "runs" / "coordination_ring" / "fcp-s0.log").read_text()
    assert "--self-play-share 0.25" in fcp
    assert "--partners coordination_ring/sp-s0,coordination_ring/sp-s1,coordination_ring/sp-s3" in fcp
    radial = (root / "runs" / "defense" / "matrix__radial_sp-s0.log").read_text()
    assert "defend radial --agent matrix/sp-s0 --bf16 --steps 4000000" in radial
    assert "end defend radial matrix/sp-s0 rc=3" in out  # a failed job is logged with its status, the queue goes on
    assert "end report-defense rc=0" in out
    assert "reproduce defense --out docs/results/defense.md" in (root / "runs" / "defense" / "report.log").read_text()


def test_queue_refuses_to_run_without_batlab_on_path(tmp_path) -> None:
    root = tmp_path / "repo"
    shutil.copytree(REPO / "scripts", root / "scripts")
    result = subprocess.run(["bash", str(root / "scripts" / "train_queue.sh")],
                            env={"PATH": "/usr/bin:/bin", "QUEUE": "cross sp 0"}, capture_output=True, text=True,
                            check=False)
    assert result.returncode == 2 and "batlab is not on PATH" in result.stderr
