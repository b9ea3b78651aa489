"""The actor-critic network of Carroll et al. 2019 (the network of the paper), for one chef's observation.

Conv 25 5x5 "same" -> Conv 25 3x3 "same" -> Conv 25 3x3 "valid" -> flatten -> 3 x Dense 64, leaky ReLU after every
layer; a shared trunk with a 6-way logits head and a scalar value head. Input: one chef's own-perspective
``(26, H, W)`` lossless encoding (any numeric dtype; converted to float here). One policy controls both chefs in
self-play mode: each chef acts on its own observation.

Choice where the sources are silent: the leaky ReLU slope is 0.2 (TensorFlow's ``tf.nn.leaky_relu`` default, which
human_aware_rl's PPO model used).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

from core.sim.constants import NUM_ACTIONS
from core.sim.encoding import NUM_CHANNELS

LEAKY_RELU_SLOPE = 0.2
BAT_TEMPERATURE = 1.5  # the paper's distillation temperature T


@dataclass(frozen=True)
class NetworkConfig:
    """Architecture of the actor-critic; stored in every checkpoint's sidecar."""

    height: int
    """Grid height H of the layout the network plays."""
    width: int
    """Grid width W."""
    in_channels: int = NUM_CHANNELS
    """Observation channels (the 26-channel lossless encoding)."""
    conv_filters: int = 25
    """Filters of each of the three convolutions."""
    hidden_size: int = 64
    """Units of each dense layer."""
    hidden_layers: int = 3
    """Number of dense layers in the trunk."""
    num_actions: int = NUM_ACTIONS
    """Size of the logits head."""

    def to_dict(self) -> dict[str, int]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> NetworkConfig:
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown network config keys {sorted(unknown)}")
        return cls(**{k: int(v) for k, v in data.items()})


class ActorCritic(nn.Module):
    """Shared-trunk policy and value network (see the module docstring)."""

    def __init__(self, config: NetworkConfig):
        super().__init__()
        if config.height < 3 or config.width < 3:
            raise ValueError(f"the 3x3 'valid' convolution needs a grid of at least 3x3, got {config.height}x{config.width}")
        self.config = config
        f = config.conv_filters
        self.conv1 = nn.Conv2d(config.in_channels, f, kernel_size=5, padding=2)
        self.conv2 = nn.Conv2d(f, f, kernel_size=3, padding=1)
        self.conv3 = nn.Conv2d(f, f, kernel_size=3, padding=0)
        flat = f * (config.height - 2) * (config.width - 2)
        sizes = [flat] + [config.hidden_size] * config.hidden_layers
        self.dense = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        self.logits_head = nn.Linear(config.hidden_size, config.num_actions)
        self.value_head = nn.Linear(config.hidden_size, 1)
        # Channels-last convolution weights: measured 1.2-1.4x faster training on this CPU (oneDNN's NHWC kernels;
        # `batlab bench train`). Only the memory layout changes: the maths and the saved tensors are the same.
        self.to(memory_format=torch.channels_last)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``obs`` (N, 26, H, W) -> (logits (N, 6), value (N,))."""
        x = obs.to(self.conv1.weight.dtype)
        for conv in (self.conv1, self.conv2, self.conv3):
            x = F.leaky_relu(conv(x), LEAKY_RELU_SLOPE)
        x = x.flatten(1)
        for layer in self.dense:
            x = F.leaky_relu(layer(x), LEAKY_RELU_SLOPE)
        return self.logits_head(x), self.value_head(x).squeeze(-1)


def policy_probs(logits: torch.Tensor, temperature: float = 1.0) -> torch.Tensor:
    """pi^T(a) = softmax(z / T); T = 1 is the policy itself, BAT's teacher uses T = 1.5."""
    if temperature <= 0:
        raise ValueError(f"temperature must be positive, got {temperature}")
    return torch.softmax(logits / temperature, dim=-1)


def greedy_actions(logits: torch.Tensor) -> torch.Tensor:
    """The deterministic action a* = argmax_a pi(a | s)."""
    return logits.argmax(dim=-1)
