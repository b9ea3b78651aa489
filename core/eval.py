"""The evaluation protocol, used by every later stage (attack, defense, dashboard, experiments).

A cell is ``games`` games of ``steps`` steps for each start state, all batched and played by any ``Policy``
(core.agents.policy) through the shared rollout loop; both chefs are played by the agent in self-play mode, a logits
policy's actions sampled from its logits (or greedy). The team score of a game is the sum of its sparse
rewards (20 a soup). Results are the mean and standard error over every game of every start state, and per state.
Deterministic given ``seed``. Observations are encoded with ``horizon = steps`` (the urgency channel switches on in
the last 40 steps of the game being played).

Cross-play (``partner=``): the agent plays one chef and the partner the other, the agent on chef 0 in the even games
of each start state and on chef 1 in the odd ones (so both sides count equally). This is how an FCP agent's reason to
exist, coordinating with agents it was not trained with, is measured (Strouse et al. 2021); the paper's protocol, and
every score in checkpoints/README.md unless it says otherwise, is self-play.

Paired games (``paired=True``): game g of every start state draws its actions from the same uniform numbers
(``CommonRandomSampler``), so the difference between two start states' scores is measured game by game with common
random numbers (``paired_differences``); the true-drop heatmap (core.attack.ground_truth) uses it. Without it every
game of every state has its own draws (the protocol every stored score was measured with).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields

import torch

from core.agents.network import ActorCritic
from core.agents.policy import ActionSampler, CommonRandomSampler, CrossPlay, LogitsPolicy, Policy, act_from_logits
from core.agents.rollout import rollout
from core.constants import DEFAULT_GAMES, DEFAULT_STEPS
from core.errors import Refused
from core.sim.layout import Layout
from core.sim.state import State, initial_state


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
    """One game as played: the state before every step and after the last (``steps + 1`` one-game ``State``s),
    the team's sparse reward and the joint action of every step. Replaying it needs no policy: the states are the
    game (the actions are for files other tools replay, core.sim.trajectory_files)."""

    states: list[State]
    rewards: list[int]
    actions: list[tuple[int, int]] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"steps": len(self.rewards), "total": sum(self.rewards)}

    def add(self, before: State, actions: torch.Tensor, sparse: torch.Tensor, *, game: int = 0) -> None:
        """Record one step of game ``game`` of a batch: the state it was taken in, its team reward and joint action."""
        self.states.append(before.index(game).clone().to("cpu"))
        self.rewards.append(int(sparse[game].sum()))
        self.actions.append((int(actions[game, 0]), int(actions[game, 1])))

    def end(self, final: State, *, game: int = 0) -> None:
        """Record the state after the last step."""
        self.states.append(final.index(game).clone().to("cpu"))


# observer(first_game, t, state, obs, logits): called after every step of every chunk, with the index of the chunk's
# first game, the step t, the chunk's games as they were when it was taken, both chefs' observations of them
# (B, 2, 26, H, W) uint8 and the policy's logits (B * 2, 6), or None for a black-box policy (no logits). The attack
# records its trajectories through it.
StepObserver = Callable[[int, int, State, torch.Tensor, torch.Tensor], None]


MEMO_MIN_ROWS = 32
"""Observations the remembered network computes at once, at least: below a few rows (1-11 on a 2-core AMD EPYC,
2026-12-17) the convolution's and matrix products' kernels round differently from a full batch's; from 12 rows on
every row came out bit for bit as in the full batch (tests/test_eval_memo.py checks it on the machine it runs on)."""
MEMO_MAX_ENTRIES = 200_000
"""Observations remembered at most per evaluation chunk (about 150 MB of keys at 9x7)."""


class RememberedLogits:
    """A network's logits remembered by observation, so that each distinct observation is computed once.

    An agent revisits the same kitchens: the 160,000 chef observations of one coordination_ring/sp-s0 cell
    (100 x 800) hold 1,472 distinct ones, matrix/sp-s0's 7,606, clear_divider/sp-s0's about 26,000. Each step looks
    its observations up by their bytes and computes only the new ones, in one batch of at least ``MEMO_MIN_ROWS``
    rows (padded), so every logit is the same float the whole batch's forward gives: the games are the same. Batches
    of at most ``MEMO_MIN_ROWS`` rows, non-uint8 or non-CPU observations, and any step after the memo is full, go
    through the network as before."""

    observes = True

    def __init__(self, network: ActorCritic) -> None:
        self.network = network
        self._rows: dict[bytes, int] = {}
        self._table: torch.Tensor | None = None

    def reset(self) -> None:
        """A new chunk of games: the network itself remembers nothing, the memo may stay (same weights)."""

    def check(self, layout: Layout) -> None:
        self.network.check(layout)

    def to(self, device: str | torch.device) -> RememberedLogits:
        self.network = self.network.to(device)
        return self

    def act(self, state: State, obs: torch.Tensor | None, sample) -> torch.Tensor:
        if obs is None:
            raise Refused("the network acts on observations: obs is None")
        return act_from_logits(self, obs, sample)

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        rows = obs.shape[0]
        if (rows <= MEMO_MIN_ROWS or obs.dtype != torch.uint8 or obs.device.type != "cpu"
                or len(self._rows) >= MEMO_MAX_ENTRIES):
            return self.network.logits(obs)
        flat = obs.reshape(rows, -1)
        width = flat.shape[1]
        data = flat.numpy().tobytes()
        keys = [data[i * width:(i + 1) * width] for i in range(rows)]
        known = self._rows
        new: dict[bytes, int] = {}
        for i, key in enumerate(keys):
            if key not in known and key not in new:
                new[key] = i
        if new:
            self._remember(flat, new)
        index = torch.tensor([known[key] for key in keys], dtype=torch.long)
        return self._table.index_select(0, index)

    def _remember(self, flat: torch.Tensor, new: dict[bytes, int]) -> None:
        """Compute the new observations (padded to ``MEMO_MIN_ROWS`` rows) and store their logits."""
        picked = list(new.values())
        picked += [picked[0]] * (MEMO_MIN_ROWS - len(picked))
        obs = flat.index_select(0, torch.tensor(picked, dtype=torch.long))
        logits = self.network.logits(obs.view(len(picked), *self._shape()))[: len(new)]
        start = len(self._rows)
        if self._table is None or self._table.shape[0] < start + len(new):
            grown = logits.new_empty(max(1024, 2 * (start + len(new))), logits.shape[1])
            if self._table is not None:
                grown[:start] = self._table[:start]
            self._table = grown
        self._table[start : start + len(new)] = logits
        for offset, key in enumerate(new):
            self._rows[key] = start + offset

    def _shape(self) -> tuple[int, int, int]:
        config = self.network.config
        return config.in_channels, config.height, config.width


def _remembered(policy: Policy) -> Policy:
    """``policy`` with its logits remembered where that keeps every game the same: our actor-critic."""
    return RememberedLogits(policy) if type(policy) is ActorCritic else policy


def mean_and_se(values: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of the mean (sample standard deviation / sqrt(n); 0 for a single value)."""
    n = len(values)
    if n == 0:
        raise Refused("no values")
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


def _check_players(policy: Policy, partner: Policy | None, layout: Layout, observer: StepObserver | None) -> None:
    """Refuse, before anything is played, what ``evaluate`` cannot do with these policies."""
    policy.check(layout)
    if partner is None:
        return
    if observer is not None:
        raise Refused("an observer sees one policy's logits; it cannot be combined with a partner")
    for role, player in (("agent", policy), ("partner", partner)):
        if not isinstance(player, LogitsPolicy):
            raise Refused(f"cross-play pairs two policies that give logits; the {role} ({type(player).__name__}) "
                             "has none: it plays both chefs itself")
    try:
        partner.check(layout)
    except ValueError as error:
        raise Refused(f"partner: {error}") from None


@torch.inference_mode()
def evaluate(
    policy: Policy,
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
    partner: Policy | None = None,
    paired: bool = False,
    horizon: int | None = None,
    progress: Callable[[float], None] | None = None,
) -> EvalResult:
    """Play ``games`` x ``steps`` from each start state (one-game ``State``s; default the standard start) with
    ``policy``, in self-play or, with ``partner``, in cross-play (see the module docstring). ``greedy`` and ``seed``
    choose how logits become actions (``ActionSampler``; ``paired``: ``CommonRandomSampler``, common random numbers
    across start states); policies without logits play by their own rules. ``horizon``: the episode length the
    urgency channel counts down to (default ``steps``; 800 with fewer steps plays the first steps of the protocol's
    games). ``progress(fraction)`` is called after every step with the fraction of all game-steps played."""
    if games < 1 or steps < 1:
        raise Refused(f"games and steps must be at least 1, got {games} and {steps}")
    device = torch.device(device)
    _check_players(policy, partner, layout, observer)
    policy = _remembered(policy.to(device))
    partner = None if partner is None else _remembered(partner.to(device))
    states = list(start_states) if start_states is not None else [initial_state(layout, device=device)]
    for i, s in enumerate(states):
        if s.batch_size != 1:
            raise Refused(f"start state {i} must be a single game, got a batch of {s.batch_size}")
    horizon = steps if horizon is None else horizon
    if horizon < steps:
        raise Refused(f"the horizon ({horizon}) must be at least the steps played ({steps})")
    sampler: ActionSampler | CommonRandomSampler = (
        CommonRandomSampler(games=games, steps=steps, greedy=greedy, seed=seed) if paired
        else ActionSampler(greedy=greedy, generator=torch.Generator(device="cpu").manual_seed(seed)))
    # All (state, game) pairs in order, played in chunks of at most max_batch games.
    pairs = [(i, g) for i in range(len(states)) for g in range(games)]
    scores = torch.zeros(len(pairs))
    recording = Recording([], []) if record else None
    for chunk_start in range(0, len(pairs), max_batch):
        chunk = pairs[chunk_start : chunk_start + max_batch]
        player = policy
        if partner is not None:  # each policy plays the rows of its chefs
            rows = cross_play_rows([g for _, g in chunk]).to(device)
            player = CrossPlay(policy, partner, rows)  # type: ignore[arg-type]
        player.reset()  # every chunk's games start afresh (the scripted pair's memories)
        if isinstance(sampler, CommonRandomSampler):
            sampler.start(torch.tensor([g for _, g in chunk]))
        tick = None if progress is None else functools.partial(
            _tick, progress, done=chunk_start, size=len(chunk), total=len(pairs), steps=steps)
        total = _play_chunk(
            layout, player, State.cat([states[i].to(device) for i, _ in chunk]), steps=steps, horizon=horizon,
            sampler=sampler, observer=None if observer is None else functools.partial(observer, chunk_start),
            recording=recording if chunk_start == 0 else None, tick=tick,
        )
        scores[chunk_start : chunk_start + len(chunk)] = total.cpu()
    per_state = []
    for i in range(len(states)):
        m, se = mean_and_se(scores[i * games : (i + 1) * games].tolist())
        per_state.append({"mean": m, "se": se})
    mean, se = mean_and_se(scores.tolist())
    return EvalResult(mean, se, games, steps, len(states), greedy, seed, per_state, scores.tolist(), recording)


def _tick(progress: Callable[[float], None], t: int, *, done: int, size: int, total: int, steps: int) -> None:
    """``progress`` after step ``t`` of a chunk of ``size`` games that follows ``done`` others, of ``total``."""
    progress((done + size * (t + 1) / steps) / total)


def paired_differences(result: EvalResult, reference: int = 0) -> list[dict[str, float]]:
    """Per start state, the mean and standard error of (score from state ``reference`` - score from it), game by
    game: with ``paired=True`` each difference is over common random numbers (the state's drop from the reference's
    score and its paired s.e.)."""
    games = result.games
    base = result.scores[reference * games : (reference + 1) * games]
    out = []
    for i in range(result.states):
        own = result.scores[i * games : (i + 1) * games]
        mean, se = mean_and_se([a - b for a, b in zip(base, own, strict=True)])
        out.append({"mean": mean, "se": se})
    return out


def _play_chunk(
    layout: Layout, player: Policy, state: State, *, steps: int, horizon: int,
    sampler: ActionSampler | CommonRandomSampler,
    observer: Callable[[int, State, torch.Tensor, torch.Tensor], None] | None, recording: Recording | None,
    tick: Callable[[int], None] | None = None,
) -> torch.Tensor:
    """One chunk's games through the shared rollout loop; (B,) team scores, game 0 recorded into ``recording``."""
    total = torch.zeros(state.batch_size, device=state.device)

    def after_step(t: int, before: State, obs: torch.Tensor | None, actions: torch.Tensor, sparse: torch.Tensor,
                   _shaped: torch.Tensor) -> None:
        total.add_(sparse.sum(1))
        if observer is not None:
            observer(t, before, obs, sampler.logits)
        if recording is not None:
            recording.add(before, actions, sparse)
        if tick is not None:
            tick(t)

    final = rollout(layout, player, state, steps=steps, horizon=horizon, sample=sampler, hook=after_step,
                    observe=observer is not None, validate=False)
    if recording is not None:
        recording.end(final)
    return total


def cross_play_table(
    models: dict[str, Policy], layout: Layout, *, games: int = DEFAULT_GAMES, steps: int = DEFAULT_STEPS,
    seed: int = 0, device: str | torch.device = "cpu",
) -> dict[str, dict[str, EvalResult]]:
    """Every pair of ``models`` in cross-play and each in self-play (the diagonal): ``table[a][b]`` is a with b.

    A pair is played once and entered both ways: with the agent on either chef in half the games, (a, b) and (b, a)
    are the same match-up with the sides of every game swapped. A model paired with itself is self-play.
    """
    if not models:
        raise Refused("no agents to pair")
    names = list(models)
    table: dict[str, dict[str, EvalResult]] = {name: {} for name in names}
    for i, a in enumerate(names):
        for b in names[i:]:
            partner = None if a == b else models[b]
            result = evaluate(models[a], layout, games=games, steps=steps, seed=seed, device=device, partner=partner)
            table[a][b] = table[b][a] = result
    return table
