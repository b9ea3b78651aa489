"""Interval bound propagation through the actor-critic, and RADIAL-PPO's adversarial loss (Oikarinen et al. 2021).

``interval_bounds`` propagates the L-inf ball [obs - eps, obs + eps] through every layer: an affine layer maps the
centre c and radius r of its input box to W c + b and |W| r; leaky ReLU is monotonic, so it maps bounds to bounds.
The result contains the network's outputs for every input in the ball (tested).

RADIAL-PPO, as its authors' PPO does it (their Procgen code; facts, not code, taken from it): the adversarial term
is PPO's clipped policy objective under the worst-case policy inside the ball (for a sample with advantage A >= 0
the lowest probability of its action, for A < 0 the highest, from the logit bounds: the worse of the two for the
clipped objective), and it replaces a share of the policy term only; the value loss and the entropy bonus stay as
in PPO:  L = kappa L_clip + (1 - kappa) L_clip_worst + c_v L_V - c_H H,  kappa = 0.5. (batlab's first version also
bounded the value and mixed the whole PPO loss; with this network's loose bounds, width 65 in the logits at
eps = 1/255 on a fresh network and 2,500-12,000 on the trained SP agents, the squared worst-case value error
dominated the gradient and a from-scratch run on coordination_ring earned no reward in 490K steps, where plain PPO
served its first soups at 160K: README, "Defenses".)

epsilon follows the schedule of the RADIAL authors' PPO (the interval-bound-propagation schedule of Gowal et al.):
0 for the first 10% of training, then from 1e-10 exponentially for a quarter of the ramp and linearly after it (the
two joined where their slopes are equal) up to eps_max = 1/255 at 80%, and eps_max to the end: the paper's "smoothly
increase from 0 to 1/255". epsilon is in the observation's own units (batlab's observations are small integer
counts, not [0, 1] pixels).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import torch
from torch.nn import functional as F

from core.agents.network import LEAKY_RELU_SLOPE, ActorCritic
from core.errors import Refused
from core.training.ppo import clipped_surrogate

RADIAL_KAPPA = 0.5
RADIAL_EPS_MAX = 1.0 / 255.0
# The epsilon schedule (module docstring): ramp from RADIAL_EPS_START to RADIAL_EPS_END of training, exponential
# from RADIAL_EPS_INIT over its first RADIAL_EPS_MID_POINT, linear after it.
RADIAL_EPS_START = 0.1
RADIAL_EPS_END = 0.8
RADIAL_EPS_INIT = 1e-10
RADIAL_EPS_MID_POINT = 0.25


def interval_bounds(model: ActorCritic, obs: torch.Tensor, eps: float):
    """(logits_lo, logits_hi, value_lo, value_hi) for every input within eps (L-inf) of ``obs``."""
    if eps < 0:
        raise Refused(f"eps must be non-negative, got {eps}")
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


@functools.lru_cache(maxsize=8)
def _mid_ratio(final_over_init: float, mid_point: float) -> float:
    """The ratio r = v_mid / v_init at which v_init * r**(t / t_mid) and the line from (t_mid, v_mid) to
    (t_end, v_final) have the same slope at t_mid: r ln(r) / m = (final/init - r) / (1 - m), solved by bisection
    on ln(r) (the left side minus the right grows with r)."""
    lo, hi = 0.0, math.log(final_over_init)
    for _ in range(200):
        mid = (lo + hi) / 2
        r = math.exp(mid)
        if r * mid / mid_point - (final_over_init - r) / (1 - mid_point) > 0:
            hi = mid
        else:
            lo = mid
    return math.exp((lo + hi) / 2)


def radial_epsilon(fraction: float, *, eps_max: float = RADIAL_EPS_MAX, start: float = RADIAL_EPS_START,
                   end: float = RADIAL_EPS_END, init: float = RADIAL_EPS_INIT,
                   mid_point: float = RADIAL_EPS_MID_POINT) -> float:
    """epsilon at ``fraction`` of training (module docstring): 0 before ``start``, ``eps_max`` from ``end`` on."""
    if not 0 <= start < end <= 1 or not 0 < mid_point < 1 or not 0 < init < eps_max:
        raise Refused(f"bad RADIAL schedule: start {start}, end {end}, mid point {mid_point}, init {init}, "
                         f"eps_max {eps_max}")
    if fraction <= start:
        return 0.0
    if fraction >= end:
        return eps_max
    mid = start + (end - start) * mid_point
    ratio = _mid_ratio(eps_max / init, mid_point)
    if fraction < mid:
        return init * ratio ** ((fraction - start) / (mid - start))
    return init * ratio + (eps_max - init * ratio) * (fraction - mid) / (end - mid)


def radial_loss(model: ActorCritic, batch: dict[str, Any], loss: torch.Tensor, stats: dict[str, float], *,
                kappa: float, eps_max: float, clip_coef: float, fixed_eps: float | None = None) -> torch.Tensor:
    """kappa L_clip + (1 - kappa) L_clip_worst in place of PPO's L_clip in ``loss`` (module docstring)."""
    eps = radial_epsilon(batch["fraction"], eps_max=eps_max) if fixed_eps is None else fixed_eps
    stats["charts/radial_eps"] = eps
    if eps == 0:
        return loss
    lo, hi, _, _ = interval_bounds(model, batch["obs"], eps)
    advantages, actions, old = batch["advantages"], batch["actions"], batch["old_logprobs"]
    nominal = F.log_softmax(batch["logits"].float(), dim=-1).gather(1, actions.unsqueeze(1)).squeeze(1)
    worst = worst_case_log_probs(lo, hi, actions, advantages >= 0)
    policy = clipped_surrogate((nominal - old).exp(), advantages, clip_coef)
    robust = clipped_surrogate((worst - old).exp(), advantages, clip_coef)
    stats["losses/radial_worst_policy"] = robust.item()
    stats["losses/radial_logit_width"] = (hi - lo).mean().item()
    return loss + (1 - kappa) * (robust - policy)


def radial_loss_hook(*, kappa: float = RADIAL_KAPPA, eps_max: float = RADIAL_EPS_MAX, clip_coef: float = 0.2,
                     fixed_eps: float | None = None):
    """A ``PPOTrainer`` loss hook: ``radial_loss`` with these settings (a partial, so it pickles into workers).

    ``fixed_eps``: this epsilon at every update instead of the schedule (``batlab bench train --radial`` times the
    update at eps_max, where the schedule would give 0 for its first 10%)."""
    if not 0 <= kappa <= 1:
        raise Refused(f"kappa must be in [0, 1], got {kappa}")
    if eps_max <= 0 or (fixed_eps is not None and fixed_eps <= 0):
        raise Refused(f"eps_max and fixed_eps must be positive, got {eps_max} and {fixed_eps}")
    return functools.partial(radial_loss, kappa=kappa, eps_max=eps_max, clip_coef=clip_coef, fixed_eps=fixed_eps)
