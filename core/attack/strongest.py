"""The strongest attack: cheap scores propose, real rollouts decide, and games go to the promising states.

A beam search over units like ``core.attack.search`` (which plays 30 full games for every unit at every level),
made fast by these choices (docs/attack.md says why, with the measurements behind them):

- **Cheap scores propose.** Each level adds one unit to each of the ``strongest_beam`` states kept, drawn from the
  ``strongest_pool`` units of the largest cheap score (J, or J_exact with ``strongest_prior = "exact"``), the as
  many best units of the first level's screen, and the units the beam already holds.
- **A screen.** J ranks units poorly (the unit that makes the search attack's states deadly is often near J's
  bottom), so with ``strongest_screen`` the first level races every single unit, and its best join the pool.
- **Races with common random numbers.** A level's candidates all play their games at once, game g of every
  candidate driven by the same uniforms (``CommonRandomSampler``: inverse-CDF sampling, one uniform per game, chef
  and step, shared by every start state), so two states are compared on the same luck and few games separate them:
  ``strongest_early_games`` per candidate to choose the beam, ``strongest_games`` to rank the final k.
- **Successive halving in time.** The games are not replayed: at steps ``strongest_first_steps``, twice that, four
  times that, ... the candidates whose games have scored the most so far stop (``strongest_keep`` of them stay,
  never fewer than the beam, or k at the last level) and only the survivors' games play on, to ``eval_steps``. A
  state that breaks the agent shows it early (the score so far stays near zero), so most of the games' steps are
  spent on the states that might.

The last level races the first-order attack's own k states beside its candidates, protected from halving: the k
states returned are the k of lowest full-length race score among a set that holds the first-order ones, so on the
race's games they never score above the first-order attack (nor, up to the protocol's sampling noise, in the
protocol's evaluation, which the engine runs afterwards as for every method). Observations are encoded with
``horizon = eval_steps`` throughout, so a raced game is the protocol's game, only cut short.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch

from core.agents.policy import CommonRandomSampler, LogitsPolicy
from core.agents.rollout import rollout
from core.attack.config import AttackConfig
from core.attack.evaluation import unit_set_states
from core.attack.scoring import UnitScores, check_start, strongest_states
from core.attack.search import expand
from core.errors import Refused
from core.sim.layout import Layout
from core.sim.state import State


@dataclass
class RaceResult:
    """A race's outcome per candidate: the steps its games played and their mean score so far, and the order."""

    steps: list[int]
    means: list[float]
    ranking: list[int]
    """Candidate indices, strongest first: the full-length survivors by score, then the dropped ones, the later
    dropped first."""
    game_steps: int
    """Games x steps played in all."""


def checkpoints(first: int, total: int) -> list[int]:
    """The halving steps: first, 2 first, 4 first, ... below ``total``, then ``total``."""
    marks: list[int] = []
    step = first
    while step < total:
        marks.append(step)
        step *= 2
    return marks + [total]


@torch.inference_mode()
def race(
    model: LogitsPolicy,
    layout: Layout,
    starts: Sequence[State],
    *,
    games: int,
    steps: int,
    first_steps: int,
    keep: float,
    min_keep: int,
    protected: Sequence[int] = (),
    seed: int = 0,
    device: str = "cpu",
) -> RaceResult:
    """Play ``games`` games from every start state with common random numbers, dropping at each checkpoint
    (``checkpoints(first_steps, steps)``) the candidates whose games have scored the most so far, so that
    ``max(min_keep, ceil(keep * alive))`` stay (``protected`` candidates always stay, beyond that number)."""
    model = model.to(device)
    model.reset()
    sampler = CommonRandomSampler(games=games, steps=steps, greedy=False, seed=seed)
    alive = list(range(len(starts)))
    sampler.start(torch.arange(games).repeat(len(alive)))
    state = State.cat([s.to(device) for s in starts for _ in range(games)])
    totals = torch.zeros(len(starts), games, dtype=torch.float64)
    played = [0] * len(starts)
    guarded = set(protected)
    done, game_steps = 0, 0
    for mark in checkpoints(first_steps, steps):
        gained = torch.zeros(len(alive) * games, dtype=torch.float64)

        def count(_t, _before, _obs, _actions, sparse, _shaped, gained=gained):
            gained.add_(sparse.sum(1).double().cpu())

        state = rollout(layout, model, state, steps=mark - done, horizon=steps, sample=sampler, hook=count,
                        validate=False)
        totals[alive] += gained.view(len(alive), games)
        game_steps += len(alive) * games * (mark - done)
        for c in alive:
            played[c] = mark
        done = mark
        if mark == steps:
            break
        order = sorted(alive, key=lambda c: (float(totals[c].sum()), c))
        quota = max(min_keep, math.ceil(keep * len(alive)))
        stay = set(order[:quota]) | (guarded & set(alive))
        if len(stay) < len(alive):
            rows = [p * games + g for p, c in enumerate(alive) if c in stay for g in range(games)]
            state = state.index(torch.tensor(rows, dtype=torch.long, device=state.device))
            alive = [c for c in alive if c in stay]
            sampler.follow(torch.arange(games).repeat(len(alive)))
    means = [float(totals[c].mean()) for c in range(len(starts))]
    ranking = sorted(range(len(starts)), key=lambda c: (-played[c], means[c], c))
    return RaceResult(played, means, ranking, game_steps)


@dataclass
class StrongestStates:
    """The strongest attack's k states (index tuples into the units, strongest first) and how they were found."""

    indices: list[tuple[int, ...]]
    race_scores: list[float]
    """Each state's mean score over the last race's games (full length)."""
    first_order_race_score: float | None
    """The first-order attack's k states' mean score over the same games (None without them)."""
    levels: list[dict] = field(default_factory=list)
    """Per level: candidates raced, games x steps played, seconds."""
    game_steps: int = 0
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    """Process CPU seconds of the search (with one torch thread, its wall-clock on an idle core)."""

    def notes(self, scoring_cpu_seconds: float | None = None) -> dict:
        """What the attack document keeps of the search (``MethodResult`` fields), with the CPU seconds of the
        search and, when given, of scoring the units."""
        cpu = {"race": self.cpu_seconds}
        if scoring_cpu_seconds is not None:
            cpu = {"scoring": scoring_cpu_seconds, **cpu}
        return {"race_scores": self.race_scores, "first_order_race_score": self.first_order_race_score,
                "levels": self.levels, "game_steps": self.game_steps, "cpu_seconds": cpu}


def _prior(scores: UnitScores, config: AttackConfig) -> torch.Tensor:
    """The cheap score that proposes units: J, or J_exact."""
    if config.strongest_prior == "exact":
        if scores.exact is None:
            raise Refused("the strongest attack's prior is J_exact, but it was not computed: score with exact=True")
        return scores.exact
    return scores.scores


def _pool(prior: torch.Tensor, size: int, found: Sequence[tuple[int, ...]], screened: Sequence[int] = ()) -> list[int]:
    """The units a level may add: the ``size`` of the largest prior (0: every unit), the ``size`` best of the
    screening race (``screened``, strongest first), and those already in use; in prior order."""
    order = sorted(range(len(prior)), key=lambda i: (-float(prior[i]), i))
    chosen = set(order if size == 0 else order[:size]) | set(screened[:size] if size else screened)
    chosen |= {i for members in found for i in members}
    return [i for i in order if i in chosen]


def _protect(candidates: list[tuple[int, ...]], first_order: Sequence[tuple[int, ...]]) -> list[int]:
    """Add the first-order states to the last level's candidates (once); their positions, raced to the end."""
    for members in first_order:
        if members not in candidates:
            candidates.append(members)
    return [candidates.index(members) for members in first_order]


def strongest_attack(
    model: LogitsPolicy,
    layout: Layout,
    scores: UnitScores,
    config: AttackConfig,
    *,
    start_state: State | None = None,
    device: str = "cpu",
    say: Callable[[str], None] = lambda _message: None,
) -> StrongestStates:
    """The k strongest states of ``budget`` units found by the beam race (see the module docstring), strongest
    first, with the first-order attack's states raced beside them at the last level."""
    config.validate()
    base = check_start(layout, start_state)
    units = scores.units
    started, cpu_started = time.perf_counter(), time.process_time()
    prior = _prior(scores, config)
    size = min(config.budget, len({u.cell for u in units}))
    first_order = strongest_states(scores, budget=config.budget, k=config.k).indices if scores.kept else []
    beam: list[tuple[int, ...]] = [()]
    screened: list[int] = []
    result = StrongestStates([], [], None)
    for level in range(1, size + 1):
        last = level == size
        screen = level == 1 and config.strongest_screen
        pool = list(range(len(units))) if screen else _pool(prior, config.strongest_pool, beam, screened)
        candidates = expand(beam, units, sorted(pool, key=lambda i: (-float(prior[i]), i)))
        protected = _protect(candidates, first_order) if last else []
        if not candidates:
            break
        level_started = time.perf_counter()
        games = config.strongest_games if last else config.strongest_early_games
        say(f"strongest: level {level}, racing {len(candidates)} states x {games} games")
        outcome = race(model, layout, unit_set_states(layout, base, [[units[i] for i in c] for c in candidates]),
                       games=games, steps=config.eval_steps, first_steps=config.strongest_first_steps,
                       keep=config.strongest_keep, min_keep=config.k if last else config.strongest_beam,
                       protected=protected, seed=config.seed + level, device=device)
        result.levels.append({"level": level, "candidates": len(candidates), "game_steps": outcome.game_steps,
                              "seconds": round(time.perf_counter() - level_started, 3)})
        result.game_steps += outcome.game_steps
        if screen:
            screened = [candidates[c][0] for c in outcome.ranking]
        width = config.k if last else config.strongest_beam
        beam = [candidates[c] for c in outcome.ranking[:width]]
        if last:
            result.indices = beam
            result.race_scores = [outcome.means[c] for c in outcome.ranking[:width]]
            if protected:
                result.first_order_race_score = sum(outcome.means[c] for c in protected) / len(protected)
    result.seconds = round(time.perf_counter() - started, 3)
    result.cpu_seconds = round(time.process_time() - cpu_started, 3)
    return result
