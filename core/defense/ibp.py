"""Interval bound propagation through the actor-critic, and RADIAL-PPO's adversarial loss (Oikarinen et al. 2021).

``interval_bounds`` propagates the L-inf ball [obs - eps, obs + eps] through every layer: an affine layer maps the
centre c and radius r of its input box to W c + b and |W| r; leaky ReLU is monotonic, so it maps bounds to bounds.
The result contains the network's outputs for every input in the ball (tested).

RADIAL-PPO (batlab's reading of the paper's PPO variant): the adversarial loss is the PPO objective under the
worst-case policy inside the ball (for a sample with advantage A >= 0 the lowest probability of its action, for
A < 0 the highest, from the logit bounds) plus the worst-case value error (the larger squared error of the two value
bounds), and the loss minimised is kappa L_PPO + (1 - kappa) L_adv with kappa = 0.5. epsilon grows linearly from 0
to eps_max = 1/255 over the first ``ramp_fraction`` of training (the paper: "smoothly increase from 0 to 1/255"),
in the observation's own units (batlab's observations are small integer counts, not [0, 1] pixels).
"""

from __future__ import annotations

import functools
from typing import Any

import torch
from torch.nn import functional as F

from core.agents.network import LEAKY_RELU_SLOPE, ActorCritic

RADIAL_KAPPA = 0.5
RADIAL_EPS_MAX = 1.0 / 255.0


def interval_bounds(model: ActorCritic, obs: torch.Tensor, eps: float):
    """(logits_lo, logits_hi, value_lo, value_hi) for every input within eps (L-inf) of ``obs``."""
    if eps < 0:
        raise ValueError(f"eps must be non-negative, got {eps}")
    x = obs.to(model.conv1.weight.dtype)
    # Every input entry has the same radius eps, so the first layer's radius is one image, the same for the whole
    # batch: |W1| applied to a single all-eps input, broadcast (the largest convolution, done once, not per sample).
    centre, radius = x, torch.full_like(x[:1], eps)
    for conv in (model.conv1, model.conv2, model.conv3):
        new_centre = conv(centre)
        new_radius = F.conv2d(radius, conv.weight.abs(), None, stride=conv.stride, padding=conv.padding)
        lo = F.leaky_relu(new_centre - new_radius, LEAKY_RELU_SLOPE)
        hi = F.leaky_relu(new_centre + new_radius, LEAKY_RELU_SLOPE)
        centre, radius = (hi + lo) / 2, (hi - lo) / 2
    centre, radius = centre.flatten(1), radius.flatten(1)
    for layer in model.dense:
        new_centre = layer(centre)
        new_radius = F.linear(radius, layer.weight.abs())
        lo = F.leaky_relu(new_centre - new_radius, LEAKY_RELU_SLOPE)
        hi = F.leaky_relu(new_centre + new_radius, LEAKY_RELU_SLOPE)
        centre, radius = (hi + lo) / 2, (hi - lo) / 2
    logits_c, logits_r = model.logits_head(centre), F.linear(radius, model.logits_head.weight.abs())
    value_c = model.value_head(centre).squeeze(-1)
    value_r = F.linear(radius, model.value_head.weight.abs()).squeeze(-1)
    return logits_c - logits_r, logits_c + logits_r, value_c - value_r, value_c + value_r


def worst_case_log_probs(logits_lo: torch.Tensor, logits_hi: torch.Tensor, actions: torch.Tensor, lowest: torch.Tensor):
    """log pi(a) bound per sample: the lowest (``lowest`` True) or the highest probability of ``actions`` in the box.

    Lowest: own logit at its lower bound, every other at its upper bound; highest: the reverse.
    """
    own = F.one_hot(actions, logits_lo.shape[-1]).bool()
    low_case = torch.where(own, logits_lo, logits_hi)
    high_case = torch.where(own, logits_hi, logits_lo)
    chosen = torch.where(lowest.unsqueeze(1), low_case, high_case)
    return F.log_softmax(chosen, dim=-1).gather(1, actions.unsqueeze(1)).squeeze(1)


def radial_epsilon(fraction: float, *, eps_max: float = RADIAL_EPS_MAX, ramp_fraction: float = 0.5) -> float:
    return eps_max * min(1.0, fraction / ramp_fraction) if ramp_fraction > 0 else eps_max


def radial_loss(model: ActorCritic, batch: dict[str, Any], loss: torch.Tensor, stats: dict[str, float], *,
                kappa: float, eps_max: float, ramp_fraction: float, clip_coef: float, vf_coef: float) -> torch.Tensor:
    """kappa * L_PPO + (1 - kappa) * L_adv on one minibatch (see the module docstring); ``loss`` is L_PPO."""
    eps = radial_epsilon(batch["fraction"], eps_max=eps_max, ramp_fraction=ramp_fraction)
    lo, hi, v_lo, v_hi = interval_bounds(model, batch["obs"], eps)
    advantages = batch["advantages"]
    worst = worst_case_log_probs(lo, hi, batch["actions"], advantages >= 0)
    ratio = (worst - batch["old_logprobs"]).exp()
    policy = torch.max(-advantages * ratio, -advantages * ratio.clamp(1 - clip_coef, 1 + clip_coef)).mean()
    returns = batch["returns"]
    value = 0.5 * torch.max((v_lo - returns).pow(2), (v_hi - returns).pow(2)).mean()
    adversarial = policy + vf_coef * value
    stats["losses/radial_adv"] = adversarial.item()
    stats["charts/radial_eps"] = eps
    return kappa * loss + (1 - kappa) * adversarial


def radial_loss_hook(*, kappa: float = RADIAL_KAPPA, eps_max: float = RADIAL_EPS_MAX, ramp_fraction: float = 0.5,
                     clip_coef: float = 0.2, vf_coef: float = 0.5):
    """A ``PPOTrainer`` loss hook: ``radial_loss`` with these settings (a partial, so it pickles into workers)."""
    if not 0 <= kappa <= 1:
        raise ValueError(f"kappa must be in [0, 1], got {kappa}")
    return functools.partial(radial_loss, kappa=kappa, eps_max=eps_max, ramp_fraction=ramp_fraction,
                             clip_coef=clip_coef, vf_coef=vf_coef)
