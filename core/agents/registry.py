"""Finding and loading agents by id, whatever made them: batlab's own checkpoints and imported agents alike.

An agent is ``<layout>/<name>`` with a JSON sidecar; its ``format`` says how to load it (``batlab``, the default:
our actor-critic in safetensors; ``onnx``: an imported graph converted to torch; ``python``: a black-box policy that
runs the user's code, loaded only with ``allow_code``). Ids are looked up under the given root (the shipped
checkpoints by default), then under the user root of imported agents (``core.paths.user_agents_root``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from core.agents.checkpoint import CHECKPOINT_ROOT, agent_paths, load_checkpoint
from core.errors import Refused
from core.paths import user_agents_root

FORMATS = ("batlab", "onnx", "python")
ALLOW_CODE_ENV = "BATLAB_ALLOW_CODE"
"""Set to 1 by the CLI's ``batlab --allow-code``: this process (and its workers) may run Python policies' code."""


def code_allowed() -> bool:
    """Whether this process was allowed to run imported Python policies (``batlab --allow-code``)."""
    return os.environ.get(ALLOW_CODE_ENV) == "1"


def agent_roots(root: Path = CHECKPOINT_ROOT) -> tuple[Path, ...]:
    """Where ids are looked up, in order: ``root``, then the imported agents (once, if they are the same)."""
    imported = user_agents_root()
    return (Path(root),) if Path(root).resolve() == imported else (Path(root), imported)


def locate_agent(agent_id: str, *, root: Path = CHECKPOINT_ROOT) -> tuple[Path, Path]:
    """(root, sidecar path) of the first root holding ``agent_id``; ``Refused`` naming the id otherwise."""
    for candidate in agent_roots(root):
        _, sidecar = agent_paths(agent_id, root=candidate)
        if sidecar.is_file():
            return candidate, sidecar
    raise Refused(f"unknown agent {agent_id!r}: no sidecar under {' or '.join(str(r) for r in agent_roots(root))}")


def read_sidecar(agent_id: str, *, root: Path = CHECKPOINT_ROOT) -> dict[str, Any] | None:
    """The sidecar of ``agent_id`` (nothing is verified), or None when no root holds it."""
    try:
        _, sidecar = locate_agent(agent_id, root=root)
    except Refused:
        return None
    return json.loads(sidecar.read_text())


def _read(sidecar_path: Path) -> dict[str, Any]:
    try:
        return json.loads(sidecar_path.read_text())
    except json.JSONDecodeError as error:
        raise Refused(f"sidecar {sidecar_path} is not valid JSON: {error}") from error


def load_agent(agent_id: str, *, root: Path = CHECKPOINT_ROOT, device: str | torch.device = "cpu",
               allow_code: bool | None = None):
    """(policy, sidecar) of ``agent_id``: a torch module for ``batlab`` and ``onnx`` agents, a black-box policy for
    ``python`` ones (which runs their code, so only with ``allow_code``; None: as ``code_allowed()`` says)."""
    _, sidecar_path = locate_agent(agent_id, root=root)
    sidecar = _read(sidecar_path)
    fmt = sidecar.get("format", "batlab")
    if fmt == "batlab":
        return load_checkpoint(sidecar_path.with_suffix(".safetensors"), device=device)
    if fmt == "onnx":
        from core.agents.imports.imported import load_onnx_agent

        return load_onnx_agent(sidecar_path, sidecar, device=device)
    if fmt == "python":
        from core.agents.imports.python_policy import load_python_agent

        return load_python_agent(sidecar, allow_code=code_allowed() if allow_code is None else allow_code)
    raise Refused(f"agent {agent_id!r}: unknown format {fmt!r} in its sidecar (known: {', '.join(FORMATS)})")


def list_agents(*, root: Path = CHECKPOINT_ROOT) -> list[dict[str, Any]]:
    """Every agent directly under ``root`` with its sidecar (unreadable sidecars are reported, not skipped)."""
    agents = []
    for sidecar_path in sorted(Path(root).glob("*/*.json")):
        agent_id = f"{sidecar_path.parent.name}/{sidecar_path.stem}"
        try:
            sidecar = json.loads(sidecar_path.read_text())
        except json.JSONDecodeError as error:
            sidecar = {"error": f"unreadable sidecar: {error}"}
        agents.append({"id": agent_id, **sidecar})
    return agents


def imported_agents() -> list[dict[str, Any]]:
    """The agents under the user root (``batlab agents import``, the dashboard's upload form)."""
    return list_agents(root=user_agents_root())
