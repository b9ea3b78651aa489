"""scripts/ holds only what the product uses: the regression check. Long work runs through the task layer (the
compute queue is ``batlab reproduce --spec queue``), and studies live with their results under docs/results/."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def test_scripts_hold_only_the_regression_check() -> None:
    assert sorted(p.name for p in SCRIPTS.iterdir() if p.name != "__pycache__") == ["check_unchanged.py"]


@pytest.mark.slow
def test_check_unchanged_explains_itself_and_refuses_unknown_options() -> None:
    run = [sys.executable, str(SCRIPTS / "check_unchanged.py")]
    shown = subprocess.run([*run, "--help"], capture_output=True, text=True, timeout=120)
    assert shown.returncode == 0 and "--out" in shown.stdout
    refused = subprocess.run([*run, "--colour", "red"], capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "unrecognized arguments: --colour red" in refused.stderr
