"""The actor-critic network of Carroll et al. 2019 (the network of the paper), for one chef's observation.

Conv 25 5x5 "same" -> Conv 25 3x3 "same" -> Conv 25 3x3 "valid" -> flatten -> 3 x Dense 64, leaky ReLU after every
layer; a shared trunk with a 6-way logits head and a scalar value head. Input: one chef's own-perspective
``(26, H, W)`` lossless encoding (any numeric dtype; converted to float here). One policy controls both chefs in
self-play mode: each chef acts on its own observation.

How the first convolution is computed when no gradient is needed (same maths, faster on CPU): an observation has
23-40 non-zero entries of its 650-1,638 (the encoding is one-hot positions and small counts), and the 5x5 "same"
convolution is linear, so on CPU integer observations (what the simulator's ``encode`` produces) go through it as a
sparse product: the convolution written as its matrix ``M`` (``C*H*W`` rows, ``F*H*W`` columns, each entry one kernel
weight or 0; cached until the weights change) and, for each observation, the sum of the rows of its non-zero entries
weighted by their values (``F.embedding_bag``). Training (gradients to the weights), float observations (the
attack's input gradients) and CUDA take ``nn.Conv2d`` itself. The two agree to float rounding (tested). Measured
with 1 torch thread, 2026-12-13, 200 observations: 0.33 ms instead of 1.51 ms on coordination_ring, 1.16 ms instead
of 3.87 ms on matrix. For PPO's minibatches it was no faster than bf16 ``nn.Conv2d`` with its backward, so training
keeps the convolution by default; ``forward(obs, sparse_grad=True)`` takes the sparse product with gradients too (the
matrix gathered from the kernel each call, so the gradient flows back to it): BAT's kick-start uses it, where it
measured 1.2x faster per float32 minibatch (core.defense.kickstart).

Choice where the sources are silent: the leaky ReLU slope is 0.2 (TensorFlow's ``tf.nn.leaky_relu`` default, which
human_aware_rl's PPO model used).
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

from core.agents.policy import NetworkPolicy
from core.errors import Refused
from core.sim.constants import NUM_ACTIONS
from core.sim.encoding import NUM_CHANNELS
from core.sim.layout import Layout

LEAKY_RELU_SLOPE = 0.2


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
            raise Refused(f"unknown network config keys {sorted(unknown)}")
        return cls(**{k: int(v) for k, v in data.items()})


@functools.cache
def _conv_matrix_index(filters: int, channels: int, k: int, pad: int, height: int, width: int) -> torch.Tensor:
    """A stride-1, "same"-padded ``k x k`` convolution on an ``height x width`` grid as a matrix: for each input entry
    (``C*H*W`` rows) and output entry (``F*H*W`` columns), the index of the kernel weight that links them in the
    flattened weight, or ``F*C*k*k`` (an appended 0) where none does. Built once per shape, on first use, and shared
    by every network of that shape (20 MB and about 0.25 s on matrix: not a per-model cost)."""
    c, y, x, o, yo, xo = torch.meshgrid(
        *(torch.arange(n) for n in (channels, height, width, filters, height, width)), indexing="ij"
    )
    ky, kx = y - yo + pad, x - xo + pad  # output (yo, xo) reads input (y, x) through tap (ky, kx)
    inside = (ky >= 0) & (ky < k) & (kx >= 0) & (kx < k)
    flat = ((o * channels + c) * k + ky.clamp(0, k - 1)) * k + kx.clamp(0, k - 1)
    return torch.where(inside, flat, filters * channels * k * k).reshape(channels * height * width, -1)


class ActorCritic(nn.Module, NetworkPolicy):
    """Shared-trunk policy and value network (see the module docstring); a ``LogitsPolicy`` (core.agents.policy)."""

    has_value = True
    """It has a value head (imported networks may not: core.agents.imports.imported)."""

    def __init__(self, config: NetworkConfig):
        super().__init__()
        if config.height < 3 or config.width < 3:
            raise Refused(f"the 3x3 'valid' convolution needs a grid of at least 3x3, got {config.height}x{config.width}")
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
        # The first convolution as a sparse product (module docstring): its matrix, built on first use.
        self._conv1_cache: tuple[tuple, torch.Tensor] | None = None

    def _conv1_matrix(self) -> torch.Tensor:
        """The first convolution's matrix ``M``, rebuilt only when the weights changed since the last call."""
        weight = self.conv1.weight
        # _version moves with every in-place change (optimizer steps, load_state_dict), data_ptr with a move.
        key = (weight._version, weight.data_ptr(), weight.dtype, weight.device)
        if self._conv1_cache is None or self._conv1_cache[0] != key:
            filters, channels, k, _ = weight.shape
            with torch.inference_mode(False), torch.no_grad():  # normal tensors, usable outside inference mode
                index = _conv_matrix_index(filters, channels, k, self.conv1.padding[0], self.config.height,
                                           self.config.width)
                matrix = torch.cat([weight.reshape(-1), weight.new_zeros(1)])[index]
            self._conv1_cache = (key, matrix)
        return self._conv1_cache[1]

    def _differentiable_conv1_matrix(self) -> torch.Tensor:
        """The first convolution's matrix gathered from the kernel (not cached): its gradient reaches the kernel."""
        weight = self.conv1.weight
        filters, channels, k, _ = weight.shape
        index = _conv_matrix_index(filters, channels, k, self.conv1.padding[0], self.config.height, self.config.width)
        return torch.cat([weight.reshape(-1), weight.new_zeros(1)])[index.to(weight.device)]

    def _sparse_conv1(self, obs: torch.Tensor, *, differentiable: bool = False) -> torch.Tensor:
        n = obs.shape[0]
        flat = obs.reshape(n, -1)
        rows, cols = flat.nonzero(as_tuple=True)  # row-major: each observation's entries are contiguous
        weight = self.conv1.weight
        values = flat[rows, cols].to(weight.dtype)
        offsets = torch.searchsorted(rows, torch.arange(n, device=obs.device))
        matrix = self._differentiable_conv1_matrix() if differentiable else self._conv1_matrix()
        out = F.embedding_bag(cols, matrix, offsets, mode="sum", per_sample_weights=values)
        return out.view(n, weight.shape[0], *obs.shape[2:]) + self.conv1.bias.view(1, -1, 1, 1)

    def forward(self, obs: torch.Tensor, *, sparse_grad: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """``obs`` (N, 26, H, W) -> (logits (N, 6), value (N,)). ``sparse_grad``: integer CPU observations take the
        sparse first convolution when gradients are needed too (module docstring)."""
        needs_grad = torch.is_grad_enabled() and self.conv1.weight.requires_grad
        if not obs.is_floating_point() and obs.device.type == "cpu" and not needs_grad:
            x = F.leaky_relu(self._sparse_conv1(obs), LEAKY_RELU_SLOPE)
        elif sparse_grad and not obs.is_floating_point() and obs.device.type == "cpu":
            # channels-last like the convolutions' weights (measured 1.07x faster than handing them NCHW)
            sparse = self._sparse_conv1(obs, differentiable=True).contiguous(memory_format=torch.channels_last)
            x = F.leaky_relu(sparse, LEAKY_RELU_SLOPE)
        else:
            x = F.leaky_relu(self.conv1(obs.to(self.conv1.weight.dtype)), LEAKY_RELU_SLOPE)
        for conv in (self.conv2, self.conv3):
            x = F.leaky_relu(conv(x), LEAKY_RELU_SLOPE)
        x = x.flatten(1)
        for layer in self.dense:
            x = F.leaky_relu(layer(x), LEAKY_RELU_SLOPE)
        return self.logits_head(x), self.value_head(x).squeeze(-1)

    # ------------------------------------------------------------------ checkpoint I/O (core.agents.checkpoint)

    def sidecar_fields(self) -> dict[str, dict[str, int]]:
        return {"network": self.config.to_dict()}

    def companion_files(self) -> dict[str, bytes]:
        """Nothing but the weights: the architecture is the sidecar's ``network``."""
        return {}

    # ------------------------------------------------------------------ the Policy protocol

    def check(self, layout: Layout) -> None:
        if (self.config.height, self.config.width) != (layout.height, layout.width):
            raise Refused(
                f"the network was built for a {self.config.width}x{self.config.height} grid, layout {layout.name!r} "
                f"is {layout.width}x{layout.height}"
            )


def train_forward(model: torch.nn.Module, obs: torch.Tensor, *, sparse: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """``model(obs)`` in a training step; with ``sparse`` batlab's network takes the sparse first convolution with its
    gradient (BAT's kick-start, PPO's ``sparse_conv1``); an imported network has no such path and runs as it is."""
    return model(obs, sparse_grad=True) if sparse and isinstance(model, ActorCritic) else model(obs)


def policy_probs(logits: torch.Tensor, temperature: float = 1.0) -> torch.Tensor:
    """pi^T(a) = softmax(z / T); T = 1 is the policy itself, BAT's teacher uses T = 1.5."""
    if temperature <= 0:
        raise Refused(f"temperature must be positive, got {temperature}")
    return torch.softmax(logits / temperature, dim=-1)


def greedy_actions(logits: torch.Tensor) -> torch.Tensor:
    """The deterministic action a* = argmax_a pi(a | s)."""
    return logits.argmax(dim=-1)
