"""An imported ONNX policy as one of our networks: ``forward(obs) -> (logits, value)`` on batlab's (N, 26, H, W)
observations, differentiable in the observation (the first-order attack) and in its weights (BAT's fine-tuning).

What the graph expects is recorded at import (``ObsSpec``): channels first (N, 26, H, W) as batlab and
human_aware_rl's torch ports write it, or channels last (N, H, W, 26) as overcooked_ai's encoding and JaxMARL do,
flattened or not; its policy output is logits, probabilities or log-probabilities; it may have a value output.

Without a value output, ``value`` is 0 for every observation until a critic is attached (``attach_critic``): BAT
attaches a fresh critic of batlab's own architecture to its student, which the kick-start leaves out of its value
term (there is no teacher value to match) and PPO's fine-tuning fits from the returns.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from core.agents.checkpoint import fill, read_weights
from core.agents.network import ActorCritic, NetworkConfig
from core.agents.policy import Sampler, act_from_logits
from core.errors import Refused
from core.sim.constants import NUM_ACTIONS
from core.sim.encoding import NUM_CHANNELS
from core.sim.layout import Layout
from core.sim.state import State

OUTPUT_KINDS = ("logits", "probs", "log-probs")
OBS_LAYOUTS = ("channels-first", "channels-last")
MAX_ONNX_BYTES = 64 * 2**20
"""Largest ONNX file accepted (the paper's network is 0.6 MB; 64 MB leaves room for much wider policies)."""


@dataclass(frozen=True)
class ObsSpec:
    """How an imported graph reads observations and what it outputs; stored in the agent's sidecar."""

    height: int
    width: int
    obs_layout: str = "channels-first"
    flatten: bool = False
    output: str = "logits"
    logits_output: int = 0
    """Index of the policy output among the graph's outputs."""
    value_output: int | None = None
    """Index of the value output, or None when the graph has none."""
    critic: bool = False
    """Whether a critic of batlab's architecture is attached (BAT's student of a value-less agent)."""

    def validate(self) -> None:
        if self.obs_layout not in OBS_LAYOUTS:
            raise Refused(f"obs layout must be one of {', '.join(OBS_LAYOUTS)}, got {self.obs_layout!r}")
        if self.output not in OUTPUT_KINDS:
            raise Refused(f"output must be one of {', '.join(OUTPUT_KINDS)}, got {self.output!r}")

    @property
    def input_shape(self) -> tuple[int, ...]:
        """One observation's shape as the graph reads it (batch dimension left out)."""
        c, h, w = NUM_CHANNELS, self.height, self.width
        shape = (c, h, w) if self.obs_layout == "channels-first" else (h, w, c)
        return (c * h * w,) if self.flatten else shape

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ObsSpec:
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise Refused(f"unknown imported-network keys {sorted(unknown)}")
        spec = cls(**data)
        spec.validate()
        return spec


class ImportedNetwork(nn.Module):
    """A converted ONNX graph behind batlab's network interface (a ``LogitsPolicy``, see core.agents.policy)."""

    observes = True

    def __init__(self, graph: nn.Module, spec: ObsSpec, graph_bytes: bytes):
        super().__init__()
        spec.validate()
        self.graph, self.spec, self.graph_bytes = graph, spec, graph_bytes
        self.critic: ActorCritic | None = None
        if spec.critic:
            self.attach_critic()

    @property
    def has_value(self) -> bool:
        """Whether ``value`` means anything: a value output of the graph or an attached critic."""
        return self.spec.value_output is not None or self.critic is not None

    def attach_critic(self, seed: int = 0) -> None:
        """Give a value-less graph a fresh critic of batlab's architecture (seeded, so runs repeat)."""
        if self.spec.value_output is not None:
            raise Refused("this graph has its own value output: no critic to attach")
        if self.critic is None:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                self.critic = ActorCritic(NetworkConfig(height=self.spec.height, width=self.spec.width))
            self.critic.to(next(self.graph.parameters(), torch.zeros(0)).device)
            self.spec = ObsSpec(**{**self.spec.to_dict(), "critic": True})

    def _graph_input(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.float()
        if self.spec.obs_layout == "channels-last":
            x = x.permute(0, 2, 3, 1)
        return x.reshape(x.shape[0], -1) if self.spec.flatten else x.contiguous()

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``obs`` (N, 26, H, W) -> (logits (N, 6), value (N,))."""
        outputs = self.graph(self._graph_input(obs))
        policy = outputs[self.spec.logits_output]
        if policy.numel() != obs.shape[0] * NUM_ACTIONS:
            raise Refused(f"the network gives action outputs of shape {tuple(policy.shape)} for {obs.shape[0]} "
                          f"observations; batlab's Overcooked has {NUM_ACTIONS} actions")
        policy = policy.reshape(obs.shape[0], NUM_ACTIONS).float()
        if self.spec.output == "probs":
            policy = policy.clamp_min(1e-12).log()
        if self.spec.value_output is not None:
            value = outputs[self.spec.value_output].reshape(obs.shape[0]).float()
        elif self.critic is not None:
            value = self.critic(obs)[1]
        else:
            value = policy.new_zeros(obs.shape[0])
        return policy, value

    # ------------------------------------------------------------------ checkpoint I/O (core.agents.checkpoint)

    def sidecar_fields(self) -> dict[str, Any]:
        return {"format": "onnx", "network": self.spec.to_dict(),
                "graph_sha256": hashlib.sha256(self.graph_bytes).hexdigest()}

    def companion_files(self) -> dict[str, bytes]:
        """The graph as imported (its weights are the safetensors file's, which fine-tuning changes)."""
        return {".onnx": self.graph_bytes}

    def to_onnx_bytes(self) -> bytes:
        """The graph with the current weights (an exported fine-tuned agent keeps its imported interface)."""
        return self.graph.to_onnx().SerializeToString()

    # ------------------------------------------------------------------ the Policy protocol

    def check(self, layout: Layout) -> None:
        if (self.spec.height, self.spec.width) != (layout.height, layout.width):
            raise Refused(f"the imported network was imported for a {self.spec.width}x{self.spec.height} grid, "
                          f"layout {layout.name!r} is {layout.width}x{layout.height}")

    def reset(self) -> None:
        """Nothing to forget: imported graphs are feed-forward (recurrent ones are refused at import)."""

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self(obs)[0]

    def act(self, state: State, obs: torch.Tensor | None, sample: Sampler) -> torch.Tensor:
        if obs is None:
            raise Refused("the imported network acts on observations: obs is None")
        return act_from_logits(self, obs, sample)


def build_network(graph_bytes: bytes, spec: ObsSpec) -> ImportedNetwork:
    """The network of an ONNX file's bytes read as ``spec`` says (nothing checked against a layout yet)."""
    from core.agents.imports.onnx_graph import convert, load_onnx_bytes  # onnx is imported only for ONNX agents

    graph = convert(load_onnx_bytes(graph_bytes, max_bytes=MAX_ONNX_BYTES))
    return ImportedNetwork(graph, spec, graph_bytes)


def load_onnx_agent(sidecar_path: Path, sidecar: dict[str, Any], *, device: str | torch.device = "cpu"):
    """(network, sidecar) of a stored ONNX agent: its graph file (digest checked) with its weights file's values."""
    graph_path = sidecar_path.with_suffix(".onnx")
    if not graph_path.is_file():
        raise Refused(f"imported agent {sidecar_path.stem!r} has no graph file {graph_path.name}")
    graph_bytes = graph_path.read_bytes()
    if hashlib.sha256(graph_bytes).hexdigest() != sidecar.get("graph_sha256"):
        raise Refused(f"{graph_path} does not match the SHA-256 in its sidecar (tampered or swapped)")
    tensors, sidecar = read_weights(sidecar_path.with_suffix(".safetensors"))
    model = build_network(graph_bytes, ObsSpec.from_dict(sidecar["network"]))
    fill(model, tensors, sidecar_path.with_suffix(".safetensors"))
    return model.to(device), sidecar
