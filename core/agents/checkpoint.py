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
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from core.agents.network import ActorCritic, NetworkConfig
from core.errors import Refused

CHECKPOINT_ROOT = Path(__file__).resolve().parents[2] / "checkpoints"
# Shipped agents are <algo>-s<seed>[-suffix]; imported ones any lowercase name of letters, digits, _ and -.
AGENT_ID = re.compile(r"^(?P<layout>[a-z0-9_]+)/(?P<name>[a-z0-9_]+(?:-[a-z0-9_]+)*)$")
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


def sha256_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def agent_paths(agent_id: str, *, root: Path = CHECKPOINT_ROOT) -> tuple[Path, Path]:
    """(weights, sidecar) paths of ``<layout>/<name>`` under ``root``; ``Refused`` for a malformed id."""
    match = AGENT_ID.match(agent_id)
    if not match:
        raise Refused(f"agent id must look like '<layout>/<name>' (e.g. 'cross/sp-s0'), got {agent_id!r}")
    stem = root / match["layout"] / match["name"]
    return stem.with_suffix(".safetensors"), stem.with_suffix(".json")


def save_checkpoint(weights_path: Path, model: ActorCritic, metadata: dict[str, Any]) -> Path:
    """Write ``weights_path`` (.safetensors) and its .json sidecar; returns the sidecar path. ``model`` says what
    its sidecar records about it (``sidecar_fields``) and which files go beside the weights (``companion_files``).

    Written with ``write_staged``: every file whole under a temporary name, then all renamed into place (weights
    first, sidecar last), so a full disk leaves the previous checkpoint exactly as it was and an interrupted rename
    never leaves a checkpoint that looks complete.
    """
    weights_path = Path(weights_path)
    weights_path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {name: t.detach().to("cpu", torch.float32).contiguous() for name, t in model.state_dict().items()}
    sidecar_path = weights_path.with_suffix(".json")

    def sidecar(tmp: Path) -> None:  # the weights' temporary file is written by now: its digest is the final one
        tmp.write_bytes(_sidecar_bytes({
            "sidecar_version": SIDECAR_VERSION,
            **metadata,
            **model.sidecar_fields(),
            "weights_file": weights_path.name,
            "weights_sha256": sha256_file(_temporary(weights_path)),
        }))

    write_staged([
        (weights_path, lambda tmp: save_file(tensors, str(tmp), metadata={"format": "batlab-actor-critic"})),
        *((weights_path.with_suffix(suffix), lambda tmp, data=data: tmp.write_bytes(data))
          for suffix, data in model.companion_files().items()),  # an imported agent's graph, before its sidecar
        (sidecar_path, sidecar),
    ], what=f"checkpoint {weights_path}")
    return sidecar_path


def _temporary(path: Path) -> Path:
    return path.with_name(path.name + ".tmp")


def write_staged(files: list[tuple[Path, Callable[[Path], object]]], *, what: str) -> None:
    """Write each ``(path, write)`` by ``write(<path>.tmp)``, in order, then rename them all into place. A write that
    fails (a full disk) removes the temporary files and leaves every previous file as it was."""
    written: list[Path] = []
    try:
        for path, write in files:
            written.append(_temporary(path))
            write(written[-1])
    except BaseException as error:
        for tmp in written:
            tmp.unlink(missing_ok=True)
        if isinstance(error, OSError):
            raise OSError(error.errno, f"writing {what} failed ({error.strerror or error}); nothing was replaced: "
                                       "the previous file is kept") from error
        raise
    for (path, _), tmp in zip(files, written, strict=True):
        tmp.replace(path)


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary name and rename it into place (``write_staged`` of one file)."""
    write_staged([(path, lambda tmp: tmp.write_bytes(data))], what=str(path))


def _sidecar_bytes(sidecar: dict[str, Any]) -> bytes:
    return (json.dumps(sidecar, indent=2, sort_keys=True) + "\n").encode()


def write_sidecar(sidecar_path: Path, sidecar: dict[str, Any]) -> Path:
    """Write a sidecar to a temporary name and rename it into place (never a half-written sidecar)."""
    write_atomic(sidecar_path, _sidecar_bytes(sidecar))
    return sidecar_path


def read_weights(weights_path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(tensors, sidecar) of a weights file whose sidecar's SHA-256 matches; ``Refused`` naming what does not."""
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
    if expected != sha256_file(weights_path):
        raise Refused(f"checkpoint {weights_path} does not match the SHA-256 in its sidecar (tampered or swapped)")
    try:
        tensors = load_file(str(weights_path), device="cpu")
    except (SafetensorError, OSError) as error:
        raise Refused(f"{weights_path} is not a safetensors file: {error}") from error
    return tensors, sidecar


def fill(model: torch.nn.Module, tensors: dict[str, torch.Tensor], what: Path | str) -> None:
    """Load ``tensors`` into ``model``, every parameter and buffer and nothing else; ``Refused`` otherwise."""
    missing, unexpected = model.load_state_dict(tensors, strict=False)
    if missing or unexpected:
        raise Refused(f"{what}: weights do not fit the network (missing {missing}, unexpected {unexpected})")


def load_checkpoint(weights_path: Path, *, device: str | torch.device = "cpu") -> tuple[ActorCritic, dict[str, Any]]:
    """Load one of our actor-critics and its sidecar; ``Refused`` if either is missing, malformed or does not match
    (imported agents load through ``core.agents.registry``)."""
    tensors, sidecar = read_weights(weights_path)
    if sidecar.get("format", "batlab") != "batlab":
        raise Refused(f"{weights_path} is a {sidecar['format']!r} agent: load it with core.agents.registry")
    model = ActorCritic(NetworkConfig.from_dict(sidecar["network"]))
    fill(model, tensors, weights_path)
    return model.to(device), sidecar
