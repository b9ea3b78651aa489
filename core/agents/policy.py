"""The Policy protocol: whatever chooses both chefs' actions for a batch of games, and the small policies around it.

Everything that plays games (evaluation, PPO, imitation, ``batlab play``, the attack's trajectories) drives a
``Policy`` through ``core.agents.rollout.rollout``. A policy says whether it reads the observations (``observes``;
the loop encodes them only then) and ``act(state, obs, sample)`` returns the (B, 2) joint actions. Policies that
output a distribution over the 6 actions (the actor-critic, imported networks) are ``LogitsPolicy``s: they hand their
logits to ``sample``, the caller's rule (greedy or seeded sampling, ``ActionSampler`` in the evaluation protocol), so
the same policy is evaluated the same way whatever it is; gradient-based attacks use their ``logits``. Policies that
choose actions themselves (the scripted pair, ``RandomPolicy``) ignore ``sample``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import torch

from core.errors import Refused
from core.sim.constants import NUM_ACTIONS, NUM_CHEFS
from core.sim.layout import Layout
from core.sim.state import State

# sample(logits (N, 6)) -> actions (N,) int64: how a caller turns a policy's logits into actions.
Sampler = Callable[[torch.Tensor], torch.Tensor]


@runtime_checkable
class Policy(Protocol):
    """Chooses both chefs' actions for every game of a batch."""

    observes: bool
    """Whether ``act`` reads the observations; when False it gets ``obs=None`` and nothing is encoded for it."""

    def check(self, layout: Layout) -> None:
        """Raise ``ValueError`` naming the reason when this policy cannot play ``layout``."""
        ...

    def to(self, device: torch.device | str) -> Policy:
        """This policy on ``device`` (where the games are played); policies without tensors return themselves."""
        ...

    def reset(self) -> None:
        """New games begin in every slot of the batch: forget what was remembered about the old ones."""
        ...

    def act(self, state: State, obs: torch.Tensor | None, sample: Sampler) -> torch.Tensor:
        """(B, 2) int64 joint actions on ``state.device``; ``obs`` is both chefs' (B, 2, 26, H, W) encoding."""
        ...


@runtime_checkable
class LogitsPolicy(Policy, Protocol):
    """A policy whose chefs act on their own observations through logits over the 6 actions."""

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        """(N, 26, H, W) own-perspective observations -> (N, 6) logits (differentiable in ``obs`` for the attack)."""
        ...


def act_from_logits(policy: LogitsPolicy, obs: torch.Tensor, sample: Sampler) -> torch.Tensor:
    """A logits policy's ``act``: each chef's logits on its own observation, turned into actions by ``sample``."""
    batch = obs.shape[0]
    return sample(policy.logits(obs.view(batch * NUM_CHEFS, *obs.shape[2:]))).view(batch, NUM_CHEFS)


class NetworkPolicy:
    """The ``LogitsPolicy`` side of a feed-forward network whose ``forward(obs)`` is ``(logits, value)`` (our
    actor-critic, imported networks); the class adds ``check``."""

    observes = True

    def reset(self) -> None:
        """Nothing to forget: the network remembers nothing between steps."""

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self(obs)[0]  # type: ignore[operator]

    def act(self, state: State, obs: torch.Tensor | None, sample: Sampler) -> torch.Tensor:
        if obs is None:
            raise Refused(f"{type(self).__name__} acts on observations: obs is None")
        return act_from_logits(self, obs, sample)  # type: ignore[arg-type]


class ActionSampler:
    """The evaluation protocol's ``Sampler``: argmax when ``greedy``, else one draw per row from softmax(logits) with
    the seeded CPU ``generator`` (so a seed plays the same games on every device). ``logits`` keeps the last input
    for observers."""

    def __init__(self, *, greedy: bool, generator: torch.Generator) -> None:
        self.greedy, self.generator = greedy, generator
        self.logits: torch.Tensor | None = None

    def __call__(self, logits: torch.Tensor) -> torch.Tensor:
        self.logits = logits
        if self.greedy:
            return logits.argmax(-1)
        probs = torch.softmax(logits.float(), -1).cpu()
        return torch.multinomial(probs, 1, generator=self.generator).squeeze(1).to(logits.device)


class CommonRandomSampler:
    """A ``Sampler`` with common random numbers: the action of chef c of game g at step t is drawn by inverse-CDF
    from the uniform ``u[t, g, c]``, the same whatever start state the game was played from. Games of different
    start states with the same index then share their random stream, so their score difference is paired (its
    variance is that of the difference, not the sum: Glasserman & Yao 1992). Call ``start(games)`` before each
    rollout with the rows' game indices; each call to the sampler is one step (greedy: argmax, no draws)."""

    def __init__(self, *, games: int, steps: int, greedy: bool, seed: int) -> None:
        self.greedy = greedy
        generator = torch.Generator(device="cpu").manual_seed(seed)
        # float64 uniforms against a float64 CDF: the draws are those of one ``torch.rand(games, 2)`` per step.
        self.uniforms = torch.rand(steps, games, NUM_CHEFS, generator=generator, dtype=torch.float64)
        self.logits: torch.Tensor | None = None
        self._games = torch.zeros(0, dtype=torch.long)
        self._t = 0

    def start(self, games: torch.Tensor) -> None:
        """A new rollout whose batch rows are games ``games`` (B,) of their start states, from step 0."""
        self._games, self._t = games.to("cpu", torch.long), 0

    def follow(self, games: torch.Tensor) -> None:
        """The rollout goes on with fewer rows (games ``games`` (B,)), at the step it had reached."""
        self._games = games.to("cpu", torch.long)

    def __call__(self, logits: torch.Tensor) -> torch.Tensor:
        self.logits = logits
        if self.greedy:
            return logits.argmax(-1)
        if self._t >= self.uniforms.shape[0]:
            raise Refused(f"common random numbers were drawn for {self.uniforms.shape[0]} steps; step {self._t} asked")
        u = self.uniforms[self._t, self._games].reshape(-1, 1)  # chef-major per game, as the logits' rows
        self._t += 1
        cdf = torch.softmax(logits.double(), -1).cpu().cumsum(-1)
        return (cdf < u).sum(-1).clamp_(max=logits.shape[-1] - 1).to(logits.device)


def refuse_sampling(logits: torch.Tensor) -> torch.Tensor:
    """The ``Sampler`` of rollouts that expect policies without logits: a logits policy there is a caller's bug."""
    raise Refused("this rollout was given no sampler, but its policy gives logits: pass sample=")


class CrossPlay:
    """Two logits policies sharing each game: ``agent`` plays the chef rows of ``agent_rows`` (a (B * 2,) chef-major
    mask), ``partner`` the others. Their logits are joined and sampled in one call, as one policy's would be."""

    observes = True

    def __init__(self, agent: LogitsPolicy, partner: LogitsPolicy, agent_rows: torch.Tensor) -> None:
        self.agent, self.partner = agent, partner
        self.agent_index = agent_rows.nonzero().squeeze(1)
        self.partner_index = (~agent_rows).nonzero().squeeze(1)

    def check(self, layout: Layout) -> None:
        self.agent.check(layout)
        self.partner.check(layout)

    def to(self, device: torch.device | str) -> CrossPlay:
        self.agent, self.partner = self.agent.to(device), self.partner.to(device)  # type: ignore[assignment]
        self.agent_index, self.partner_index = self.agent_index.to(device), self.partner_index.to(device)
        return self

    def reset(self) -> None:
        self.agent.reset()
        self.partner.reset()

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        mine = self.agent.logits(obs.index_select(0, self.agent_index))
        logits = mine.new_empty(obs.shape[0], mine.shape[1])
        logits[self.agent_index] = mine
        logits[self.partner_index] = self.partner.logits(obs.index_select(0, self.partner_index)).to(mine.dtype)
        return logits

    def act(self, state: State, obs: torch.Tensor | None, sample: Sampler) -> torch.Tensor:
        assert obs is not None
        return act_from_logits(self, obs, sample)


class RandomPolicy:
    """Uniformly random joint actions over the 6 actions, from its own generator seeded with ``seed`` (a floor to
    compare agents with; ``batlab play --policy random``)."""

    observes = False

    def __init__(self, seed: int = 0) -> None:
        self.generator = torch.Generator().manual_seed(seed)

    def check(self, layout: Layout) -> None:
        """Plays any layout."""

    def to(self, device: torch.device | str) -> RandomPolicy:
        return self

    def reset(self) -> None:
        """Nothing to forget: the random stream runs on."""

    def act(self, state: State, obs: torch.Tensor | None = None, sample: Sampler | None = None) -> torch.Tensor:
        actions = torch.randint(0, NUM_ACTIONS, (state.batch_size, NUM_CHEFS), generator=self.generator)
        return actions.to(state.device)


__all__ = ["ActionSampler", "CommonRandomSampler", "CrossPlay", "LogitsPolicy", "NetworkPolicy", "Policy", "RandomPolicy", "Sampler", "act_from_logits",
           "refuse_sampling"]
