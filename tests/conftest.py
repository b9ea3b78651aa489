"""Shared fixtures: torch threads capped at 2 (the CI machine's cores), layouts by name."""

from __future__ import annotations

import pytest
import torch

from core.sim.layouts import load_layout

torch.set_num_threads(2)


@pytest.fixture
def coordination_ring():
    return load_layout("coordination_ring")
