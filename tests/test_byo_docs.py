"""The "Bring your own agent" page's commands, run exactly as written on a tiny model, and the imported agent's
attack heatmap served by the dashboard's API."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

ROOT = Path(__file__).resolve().parent.parent
PAGE = ROOT / "docs" / "byo-agent.md"


def page_commands() -> list[str]:
    """Every line of the page's ```bash blocks (```text blocks, e.g. `batlab serve`, are not run)."""
    blocks = re.findall(r"```bash\n(.*?)```", PAGE.read_text(), flags=re.DOTALL)
    return [line for block in blocks for line in block.splitlines() if line.strip()]


def test_the_page_runs_python_and_batlab_only():
    commands = page_commands()
    assert commands and all(c.split()[0] in ("python", "batlab") for c in commands)


@pytest.mark.slow
def test_bring_your_own_agent_walkthrough(tmp_path, user_home):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    bin_dir = Path(sys.executable).parent
    for command in page_commands():
        argv = shlex.split(command)
        argv[0] = sys.executable if argv[0] == "python" else str(bin_dir / "batlab")
        if argv[1:2] and argv[1].endswith(".py"):
            argv[1] = str(ROOT / argv[1])
        done = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600, check=False)
        assert done.returncode == 0, f"{command}\n{done.stdout}\n{done.stderr}"
    document = json.loads((tmp_path / "runs" / "tiny" / "attack.json").read_text())
    assert document["agent"] == "cramped_room/tiny" and (tmp_path / "runs" / "tiny" / "heatmap.html").is_file()

    from app.main import create_app
    from app.settings import Settings

    settings = Settings(data_dir=user_home, max_games=8, max_steps=100, start_viser=False)
    with TestClient(create_app(settings, jobs=False)) as client:
        listed = {a["id"]: a for a in client.get("/api/agents").json()}
        assert listed["cramped_room/tiny"]["source"] == "imported"
        attack = client.post("/api/attacks", json={"agent": "cramped_room/tiny", "k": 2, "trajectories": 2,
                                                   "trajectory_steps": 40})
        assert attack.status_code == 200, attack.text
        units = attack.json()["units"]
        assert units and all(u["j"] is not None for u in units)
