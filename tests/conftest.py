"""Shared fixtures: torch threads within the CI machine's 2 cores, an empty BATLAB_HOME per test, layouts by name."""

from __future__ import annotations

import os

import pytest
import torch

from core.sim.layouts import load_layout

# Two cores: one torch thread per pytest-xdist worker (two workers), two threads when the suite runs alone.
torch.set_num_threads(1 if os.environ.get("PYTEST_XDIST_WORKER") else 2)


@pytest.fixture(autouse=True)
def user_home(tmp_path_factory, monkeypatch):
    """Every test gets its own empty BATLAB_HOME: imported agents and kitchens never land in the repository."""
    home = tmp_path_factory.mktemp("batlab-home")
    monkeypatch.setenv("BATLAB_HOME", str(home))
    return home


@pytest.fixture
def coordination_ring():
    return load_layout("coordination_ring")
