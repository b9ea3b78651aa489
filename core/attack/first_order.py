"""The paper's first-order attack objective (equation 4) and the frequency filter.

For a unit perturbation u of the start state s_0, with recorded states s_t and deterministic actions a*_t,

    J(u) = sum_t sum_chefs  d pi(a*_t | s_t) / d s_t  .  (s_0 - s_0(u)),

where s_0(u) - s_0 is the change u makes to the encoded start state, assumed time-invariant (Assumption 1). It is
computed here by encoding the perturbed and the clean start state (``unit_deltas``), so every channel a unit
touches counts (a 3-onion pot also changes the soup, cook-time and onions-in-soup channels). Because the change is
the same at every step, J(u) = G . (s_0 - s_0(u)) with G = sum_t d pi(a*_t | s_t) / d s_t, one gradient per chef
perspective, accumulated in batched autograd passes. Larger J: the unit lowers the probability of the agent's own
actions more, to first order, so a stronger expected attack.

Frequency filter (paper: "we filter out perturbations that have been observed in the collected trajectories over a
frequency threshold p_freq"): a unit's frequency is the fraction of recorded (trajectory, step) states in which its
object already lies at its cell (an onion / a dish on that counter; exactly ``count`` onions in that pot, cooking or
not). The paper gives no value; batlab's default p_freq = 0.05 (seen in more than 1 step in 20 means in-distribution).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from core.agents.network import ActorCritic
from core.attack.trajectories import Trajectories
from core.errors import Refused
from core.sim.constants import Obj
from core.sim.encoding import NUM_CHANNELS, encode
from core.sim.layout import Layout
from core.sim.perturb import UnitPerturbation, apply_perturbations
from core.sim.state import State

GRADIENT_CHUNK = 2048  # (step, game) pairs per autograd pass: 4,096 observations


def unit_deltas(layout: Layout, base: State, units: Sequence[UnitPerturbation], *, horizon: int) -> torch.Tensor:
    """(U, 2, 26, H, W) float32: encode(base with u applied) - encode(base) for every unit, both chefs."""
    if base.batch_size != 1:
        raise Refused(f"the start state must be a single game, got a batch of {base.batch_size}")
    if not units:
        return torch.zeros(0, 2, NUM_CHANNELS, layout.height, layout.width)
    perturbed = State.cat([apply_perturbations(layout, base, [u]) for u in units])
    clean = encode(layout, base, horizon=horizon, dtype=torch.float32)
    return encode(layout, perturbed, horizon=horizon, dtype=torch.float32) - clean


def distinct_samples(obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """The distinct (perspective, action, observation) samples of ``obs`` (N, 2, C, H, W) uint8 and ``actions``
    (N, 2): their observations (M, C, H, W), perspectives (M,), actions (M,) and counts (M,), in sorted order.

    A recorded trajectory revisits the same observations often (about 1,500 distinct chef observations in 32,000 on
    coordination_ring), and each one's gradient is the same every time, so G takes one gradient per distinct sample
    weighted by its count."""
    n, chefs = actions.shape
    flat = obs.reshape(n * chefs, -1).numpy()
    keys = np.empty((n * chefs, flat.shape[1] + 2), dtype=np.uint8)
    keys[:, 0] = np.tile(np.arange(chefs, dtype=np.uint8), n)
    keys[:, 1] = actions.reshape(-1).numpy().astype(np.uint8)
    keys[:, 2:] = flat
    rows = keys.view(np.dtype((np.void, keys.shape[1]))).ravel()
    _, first, counts = np.unique(rows, return_index=True, return_counts=True)
    chosen = torch.from_numpy(first)
    return (obs.reshape(n * chefs, *obs.shape[2:])[chosen], torch.from_numpy(keys[first, 0].astype(np.int64)),
            torch.from_numpy(keys[first, 1].astype(np.int64)), torch.from_numpy(counts))


def probability_gradient(
    model: ActorCritic, trajectories: Trajectories, *, chunk: int = GRADIENT_CHUNK
) -> torch.Tensor:
    """G (2, 26, H, W): sum over recorded steps of d pi(a*_t | s_t) / d s_t, separately for each chef's perspective
    (one gradient per distinct sample times its count, summed in float64: ``distinct_samples``)."""
    device = next(model.parameters()).device
    model = model.eval()
    _, _, _, channels, h, w = trajectories.obs.shape
    obs, perspective, actions, counts = distinct_samples(
        trajectories.obs.reshape(-1, 2, channels, h, w).cpu(), trajectories.greedy_actions.reshape(-1, 2).cpu())
    total = torch.zeros(2, channels, h, w, dtype=torch.float64)
    for start in range(0, obs.shape[0], 2 * chunk):
        part = slice(start, start + 2 * chunk)
        x = obs[part].to(device).float().requires_grad_(True)
        logits, _ = model(x)
        chosen = torch.softmax(logits, dim=-1).gather(1, actions[part].to(device).unsqueeze(1)).squeeze(1)
        (grad,) = torch.autograd.grad(chosen.sum(), x)
        weighted = grad.cpu().double() * counts[part].double().view(-1, 1, 1, 1)
        total.index_add_(0, perspective[part], weighted)
    return total.float()


def first_order_scores(gradient: torch.Tensor, deltas: torch.Tensor) -> torch.Tensor:
    """J(u) = G . (s_0 - s_0(u)) for every unit: (U,) float64."""
    return -(deltas.double() * gradient.double().unsqueeze(0)).flatten(1).sum(1)


@torch.no_grad()
def exact_objective_scores(
    model: ActorCritic, layout: Layout, trajectories: Trajectories, units: Sequence[UnitPerturbation], *,
    horizon: int, chunk: int = 8192,
) -> torch.Tensor:
    """J_exact(u) = sum_t sum_chefs [pi(a*_t | s_t) - pi(a*_t | s_hat_t(u))], beyond the paper (U,) float64.

    The objective of the paper's equation (3) evaluated without the first-order step: s_hat_t(u) is the recorded
    state with u's objects added where their cells are free (Assumption 1, ``apply_where_free``), one forward pass
    per unit over every recorded state. It tells whether a weak attack comes from the linearisation or from the
    objective itself. Costs U forward passes over the trajectories (seconds, not milliseconds).
    """
    from core.sim.perturb import apply_where_free

    device = next(model.parameters()).device
    model = model.eval()
    states = trajectories.states
    actions = trajectories.greedy_actions.reshape(-1)  # (T * N * 2,) row-major over (state, chef)
    shape = (-1, NUM_CHANNELS, layout.height, layout.width)

    def total_probability(batch: State) -> float:
        total = 0.0
        for start in range(0, batch.batch_size, chunk // 2):
            part = batch.index(slice(start, start + chunk // 2)).to(device)
            logits, _ = model(encode(layout, part, horizon=horizon).reshape(shape))
            chosen = actions[2 * start : 2 * start + logits.shape[0]].to(device)
            total += float(torch.softmax(logits.double(), -1).gather(1, chosen.unsqueeze(1)).sum())
        return total

    clean = total_probability(states)
    return torch.tensor([clean - total_probability(apply_where_free(layout, states, [u])) for u in units],
                        dtype=torch.float64)


def unit_frequencies(layout: Layout, trajectories: Trajectories, units: Sequence[UnitPerturbation]) -> torch.Tensor:
    """(U,) fraction of recorded states in which the unit's object is already at its cell (see the module docstring)."""
    objects = trajectories.objects.flatten(0, 1)
    pots = trajectories.pot_onions.flatten(0, 1)
    out = torch.zeros(len(units), dtype=torch.float64)
    for i, unit in enumerate(units):
        index = layout.cell_index(unit.cell)
        if unit.kind == "pot_onions":
            seen = pots[:, index] == unit.count
        else:
            seen = objects[:, index] == int(Obj.ONION if unit.kind == "onion" else Obj.DISH)
        out[i] = seen.double().mean()
    return out
