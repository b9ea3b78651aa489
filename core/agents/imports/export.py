"""Our agents out to ONNX, the format the rest of the ecosystem (onnxruntime, SB3/RLlib tooling, JAX via onnx2jax)
reads: input ``obs`` (N, 26, H, W) float32, outputs ``logits`` (N, 6) and ``value`` (N,)."""

from __future__ import annotations

from pathlib import Path

from core.agents.checkpoint import CHECKPOINT_ROOT, write_atomic
from core.agents.imports.imported import ImportedNetwork
from core.agents.imports.onnx_export import export_actor_critic
from core.agents.network import ActorCritic
from core.agents.registry import load_agent
from core.errors import Refused


def export_agent(agent_id: str, out: Path, *, root: Path = CHECKPOINT_ROOT) -> Path:
    """Write ``agent_id`` as an ONNX file at ``out``. An imported ONNX agent is written with its current weights
    and its own interface (what it read and output when imported; an attached critic is not part of the graph)."""
    model, _ = load_agent(agent_id, root=root, allow_code=False)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(model, ActorCritic):
        export_actor_critic(model, out)
    elif isinstance(model, ImportedNetwork):
        write_atomic(out, model.to_onnx_bytes())
    else:
        raise Refused(f"{agent_id} is a {type(model).__name__}, which has no network to export")
    return out
