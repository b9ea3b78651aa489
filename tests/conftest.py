"""Shared fixtures: torch threads capped at 2 (the CI machine's cores), an empty BATLAB_HOME per test, layouts by name."""

from __future__ import annotations

import pytest
import torch

from core.sim.layouts import load_layout

torch.set_num_threads(2)


@pytest.fixture(autouse=True)
def user_home(tmp_path_factory, monkeypatch):
    """Every test gets its own empty BATLAB_HOME: imported agents and kitchens never land in the repository."""
    home = tmp_path_factory.mktemp("batlab-home")
    monkeypatch.setenv("BATLAB_HOME", str(home))
    return home


@pytest.fixture
def coordination_ring():
    return load_layout("coordination_ring")
