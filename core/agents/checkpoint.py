"""Checkpoint I/O: weights in safetensors plus a JSON sidecar; loading never unpickles anything.

An agent ``<layout>/<algo>-s<seed>`` lives at ``checkpoints/<layout>/<algo>-s<seed>.safetensors`` with
``<algo>-s<seed>.json`` beside it. The sidecar records what produced the weights (layout, algorithm, seed, steps,
network config, training arguments, wall-clock, hardware, evaluated score with its protocol, code version) and the
SHA-256 of the weights file, so a tampered or swapped file is refused.
"""

from __future__ import annotations

import hashlib
import json
import re
import subprocess
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from core.agents.network import ActorCritic, NetworkConfig
from core.errors import Refused

CHECKPOINT_ROOT = Path(__file__).resolve().parents[2] / "checkpoints"
AGENT_ID = re.compile(r"^(?P<layout>[a-z0-9_]+)/(?P<name>[a-z0-9_]+-s\d+(?:-[a-z0-9_]+)*)$")
SIDECAR_VERSION = 1


def code_version() -> str:
    """The git commit of the working tree (with ``-dirty`` when it has changes), or ``unknown``."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
        return commit + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def agent_paths(agent_id: str, *, root: Path = CHECKPOINT_ROOT) -> tuple[Path, Path]:
    """(weights, sidecar) paths of ``<layout>/<algo>-s<seed>``; ``ValueError`` for a malformed id."""
    match = AGENT_ID.match(agent_id)
    if not match:
        raise Refused(f"agent id must look like '<layout>/<algo>-s<seed>' (e.g. 'cross/sp-s0'), got {agent_id!r}")
    stem = root / match["layout"] / match["name"]
    return stem.with_suffix(".safetensors"), stem.with_suffix(".json")


def save_checkpoint(weights_path: Path, model: ActorCritic, metadata: dict[str, Any]) -> Path:
    """Write ``weights_path`` (.safetensors) and its .json sidecar; returns the sidecar path.

    Both files are written to temporary names and renamed into place (weights first, sidecar last), so an
    interrupted write never leaves a half-written checkpoint that looks complete.
    """
    weights_path = Path(weights_path)
    weights_path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {name: t.detach().to("cpu", torch.float32).contiguous() for name, t in model.state_dict().items()}
    tmp_weights = weights_path.with_name(weights_path.name + ".tmp")
    save_file(tensors, str(tmp_weights), metadata={"format": "batlab-actor-critic"})
    digest = _sha256(tmp_weights)
    sidecar = {
        "sidecar_version": SIDECAR_VERSION,
        **metadata,
        "network": model.config.to_dict(),
        "weights_file": weights_path.name,
        "weights_sha256": digest,
    }
    tmp_weights.replace(weights_path)
    return write_sidecar(weights_path.with_suffix(".json"), sidecar)


def write_sidecar(sidecar_path: Path, sidecar: dict[str, Any]) -> Path:
    """Write a sidecar to a temporary name and rename it into place (never a half-written sidecar)."""
    tmp_sidecar = sidecar_path.with_name(sidecar_path.name + ".tmp")
    tmp_sidecar.write_text(json.dumps(sidecar, indent=2, sort_keys=True) + "\n")
    tmp_sidecar.replace(sidecar_path)
    return sidecar_path


def load_checkpoint(weights_path: Path, *, device: str | torch.device = "cpu") -> tuple[ActorCritic, dict[str, Any]]:
    """Load a model and its sidecar; ``ValueError`` if either is missing, malformed or does not match."""
    weights_path = Path(weights_path)
    sidecar_path = weights_path.with_suffix(".json")
    if not weights_path.is_file():
        raise Refused(f"no checkpoint weights at {weights_path}")
    if not sidecar_path.is_file():
        raise Refused(f"checkpoint {weights_path} has no JSON sidecar at {sidecar_path}")
    try:
        sidecar = json.loads(sidecar_path.read_text())
    except json.JSONDecodeError as error:
        raise Refused(f"sidecar {sidecar_path} is not valid JSON: {error}") from error
    expected = sidecar.get("weights_sha256")
    if expected != _sha256(weights_path):
        raise Refused(f"checkpoint {weights_path} does not match the SHA-256 in its sidecar (tampered or swapped)")
    try:
        tensors = load_file(str(weights_path), device="cpu")
    except (SafetensorError, OSError) as error:
        raise Refused(f"{weights_path} is not a safetensors file: {error}") from error
    config = NetworkConfig.from_dict(sidecar["network"])
    model = ActorCritic(config)
    missing, unexpected = model.load_state_dict(tensors, strict=False)
    if missing or unexpected:
        raise Refused(f"{weights_path}: weights do not fit the network (missing {missing}, unexpected {unexpected})")
    return model.to(device), sidecar


def load_agent(agent_id: str, *, root: Path = CHECKPOINT_ROOT, device: str | torch.device = "cpu"):
    """Load the shipped (or job-made) agent ``<layout>/<algo>-s<seed>``."""
    weights, _ = agent_paths(agent_id, root=root)
    if not weights.is_file():
        raise Refused(f"unknown agent {agent_id!r}: no file {weights}")
    return load_checkpoint(weights, device=device)


def read_sidecar(agent_id: str, *, root: Path = CHECKPOINT_ROOT) -> dict[str, Any] | None:
    """The sidecar of ``agent_id`` under ``root`` when both its files exist (nothing is verified), else None."""
    weights, sidecar = agent_paths(agent_id, root=root)
    return json.loads(sidecar.read_text()) if weights.is_file() and sidecar.is_file() else None


def list_agents(*, root: Path = CHECKPOINT_ROOT) -> list[dict[str, Any]]:
    """Every agent under ``root`` with its sidecar (unreadable sidecars are reported, not skipped)."""
    agents = []
    for sidecar_path in sorted(root.glob("*/*.json")):
        agent_id = f"{sidecar_path.parent.name}/{sidecar_path.stem}"
        try:
            sidecar = json.loads(sidecar_path.read_text())
        except json.JSONDecodeError as error:
            sidecar = {"error": f"unreadable sidecar: {error}"}
        agents.append({"id": agent_id, **sidecar})
    return agents
