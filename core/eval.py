"""The evaluation protocol, used by every later stage (attack, defense, dashboard, experiments).

A cell is ``games`` games of ``steps`` steps for each start state, all batched; both chefs are played by the agent
in self-play mode, actions sampled from the policy (or greedy). The team score of a game is the sum of its sparse
rewards (20 a soup). Results are the mean and standard error over every game of every start state, and per state.
Deterministic given ``seed``. Observations are encoded with ``horizon = steps`` (the urgency channel switches on in
the last 40 steps of the game being played).

Cross-play (``partner=``): the agent plays one chef and the partner the other, the agent on chef 0 in the even games
of each start state and on chef 1 in the odd ones (so both sides count equally). This is how an FCP agent's reason to
exist, coordinating with agents it was not trained with, is measured (Strouse et al. 2021); the paper's protocol, and
every score in checkpoints/README.md unless it says otherwise, is self-play.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Callable, Sequence

import torch

from core.agents.network import ActorCritic
from core.sim.dynamics import step as sim_step
from core.sim.encoding import NUM_CHANNELS, encode
from core.sim.layout import Layout
from core.sim.scripted import ScriptedPair
from core.sim.state import State, initial_state

DEFAULT_GAMES = 100
DEFAULT_STEPS = 800


@dataclass
class EvalResult:
    mean: float
    se: float
    games: int
    steps: int
    states: int
    greedy: bool
    seed: int
    per_state: list[dict[str, float]]
    scores: list[float]
    recorded: Recording | None = None
    """Game 0 of start state 0, step by step, when ``record=True`` (the dashboard's replays)."""

    def to_dict(self) -> dict:
        data = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "recorded"}
        if self.recorded is not None:
            data["recorded"] = self.recorded.to_dict()
        return data


@dataclass
class Recording:
    """One game as played: the state before every step and after the last (``steps + 1`` one-game ``State``s) and
    the team's sparse reward of every step. Replaying it needs no policy: the states are the game."""

    states: list[State]
    rewards: list[int]

    def to_dict(self) -> dict:
        return {"steps": len(self.rewards), "total": sum(self.rewards)}


# observer(first_game, t, state, obs, logits): called every step of every chunk before the step is taken, with the
# index of the chunk's first game, the step t, the chunk's games, both chefs' observations (B, 2, 26, H, W) uint8 and
# the policy's logits (B * 2, 6). The attack records its trajectories through it.
StepObserver = Callable[[int, int, State, torch.Tensor, torch.Tensor], None]


def mean_and_se(values: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of the mean (sample standard deviation / sqrt(n); 0 for a single value)."""
    n = len(values)
    if n == 0:
        raise ValueError("no values")
    mean = sum(values) / n
    if n == 1:
        return mean, 0.0
    variance = sum((v - mean) ** 2 for v in values) / (n - 1)
    return mean, math.sqrt(variance / n)


def cross_play_rows(games: Sequence[int]) -> torch.Tensor:
    """Cross-play's (len(games) * 2,) row mask, chef-major per game: True where the agent plays, i.e. chef 0 of the
    even games and chef 1 of the odd ones (game indices count within a start state)."""
    side = torch.tensor([g % 2 for g in games], dtype=torch.long)
    return (torch.arange(2) == side[:, None]).reshape(-1)


@torch.inference_mode()
def evaluate(
    model: ActorCritic | ScriptedPair,
    layout: Layout,
    *,
    games: int = DEFAULT_GAMES,
    steps: int = DEFAULT_STEPS,
    start_states: Sequence[State] | None = None,
    greedy: bool = False,
    seed: int = 0,
    device: str | torch.device = "cpu",
    max_batch: int = 4096,
    observer: StepObserver | None = None,
    record: bool = False,
    partner: ActorCritic | None = None,
) -> EvalResult:
    """Play ``games`` x ``steps`` from each start state (one-game ``State``s; default the standard start), in self-play
    or, with ``partner``, in cross-play (see the module docstring)."""
    if games < 1 or steps < 1:
        raise ValueError(f"games and steps must be at least 1, got {games} and {steps}")
    device = torch.device(device)
    scripted = isinstance(model, ScriptedPair)
    if partner is not None:
        if scripted or isinstance(partner, ScriptedPair):
            raise ValueError("cross-play pairs two policies; the scripted pair plays both chefs itself")
        if observer is not None:
            raise ValueError("an observer sees one policy's logits; it cannot be combined with a partner")
        if (partner.config.height, partner.config.width) != (layout.height, layout.width):
            raise ValueError(
                f"the partner was built for a {partner.config.width}x{partner.config.height} grid, layout "
                f"{layout.name!r} is {layout.width}x{layout.height}"
            )
        partner = partner.to(device).eval()
    if scripted:
        if model.layout.name != layout.name:
            raise ValueError(f"the scripted pair plays {model.layout.name!r}, not {layout.name!r}")
        if observer is not None:
            raise ValueError("the scripted pair has no policy logits to observe")
    else:
        model = model.to(device).eval()
    if not scripted and (model.config.height != layout.height or model.config.width != layout.width):
        raise ValueError(
            f"the agent was built for a {model.config.width}x{model.config.height} grid, layout {layout.name!r} is "
            f"{layout.width}x{layout.height}"
        )
    states = list(start_states) if start_states is not None else [initial_state(layout, device=device)]
    for i, s in enumerate(states):
        if s.batch_size != 1:
            raise ValueError(f"start state {i} must be a single game, got a batch of {s.batch_size}")
    generator = torch.Generator(device="cpu").manual_seed(seed)
    # All (state, game) pairs in order, played in chunks of at most max_batch games.
    pairs = [(i, g) for i in range(len(states)) for g in range(games)]
    scores = torch.zeros(len(pairs))
    recording = Recording([], []) if record else None
    for chunk_start in range(0, len(pairs), max_batch):
        chunk = pairs[chunk_start : chunk_start + max_batch]
        state = State.cat([states[i].to(device) for i, _ in chunk])
        batch = len(chunk)
        obs = torch.empty(batch, 2, NUM_CHANNELS, layout.height, layout.width, dtype=torch.uint8, device=device)
        total = torch.zeros(batch, device=device)
        if scripted:
            model.reset()  # every chunk's games start with fresh planner memories
        if partner is not None:  # each policy runs on the rows it plays
            agent_rows = cross_play_rows([g for _, g in chunk]).to(device)
            agent_index, partner_index = agent_rows.nonzero().squeeze(1), (~agent_rows).nonzero().squeeze(1)
        for t in range(steps):
            if scripted:  # a planner, not a policy: its joint actions directly (greedy and seed do not apply)
                actions = model.act(state).reshape(-1)
            else:
                encode(layout, state, horizon=steps, out=obs)
                flat = obs.view(batch * 2, NUM_CHANNELS, layout.height, layout.width)
                if partner is None:
                    logits, _ = model(flat)
                else:
                    mine, _ = model(flat.index_select(0, agent_index))
                    logits = mine.new_empty(batch * 2, mine.shape[1])
                    logits[agent_index] = mine
                    logits[partner_index] = partner(flat.index_select(0, partner_index))[0].to(mine.dtype)
                if observer is not None:
                    observer(chunk_start, t, state, obs, logits)
                if greedy:
                    actions = logits.argmax(-1)
                else:
                    probs = torch.softmax(logits.float(), -1).cpu()
                    actions = torch.multinomial(probs, 1, generator=generator).squeeze(1).to(device)
            if recording is not None and chunk_start == 0:
                recording.states.append(state.index(0).clone().to("cpu"))
            state, sparse, _ = sim_step(layout, state, actions.view(batch, 2), validate=False)
            total += sparse.sum(1)
            if recording is not None and chunk_start == 0:
                recording.rewards.append(int(sparse[0].sum()))
        if recording is not None and chunk_start == 0:
            recording.states.append(state.index(0).clone().to("cpu"))
        scores[chunk_start : chunk_start + batch] = total.cpu()
    per_state = []
    for i in range(len(states)):
        m, se = mean_and_se(scores[i * games : (i + 1) * games].tolist())
        per_state.append({"mean": m, "se": se})
    mean, se = mean_and_se(scores.tolist())
    return EvalResult(mean, se, games, steps, len(states), greedy, seed, per_state, scores.tolist(), recording)


def cross_play_table(
    models: dict[str, ActorCritic], layout: Layout, *, games: int = DEFAULT_GAMES, steps: int = DEFAULT_STEPS,
    seed: int = 0, device: str | torch.device = "cpu",
) -> dict[str, dict[str, EvalResult]]:
    """Every pair of ``models`` in cross-play and each in self-play (the diagonal): ``table[a][b]`` is a with b.

    A pair is played once and entered both ways: with the agent on either chef in half the games, (a, b) and (b, a)
    are the same match-up with the sides of every game swapped. A model paired with itself is self-play.
    """
    if not models:
        raise ValueError("no agents to pair")
    names = list(models)
    table: dict[str, dict[str, EvalResult]] = {name: {} for name in names}
    for i, a in enumerate(names):
        for b in names[i:]:
            partner = None if a == b else models[b]
            result = evaluate(models[a], layout, games=games, steps=steps, seed=seed, device=device, partner=partner)
            table[a][b] = table[b][a] = result
    return table
