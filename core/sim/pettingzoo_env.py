"""A PettingZoo ``ParallelEnv`` of one Overcooked game, each chef its own agent (``chef_0``, ``chef_1``).

A thin shell around ``core.sim.env.OvercookedEnv`` (which steps through the batched simulator): no game logic here.

* ``observation_space(agent)``: that chef's lossless encoding, ``Box`` ``(26, H, W)`` ``uint8`` (the gymnasium env's
  observation is both chefs' encodings stacked; agent ``chef_i`` gets row ``i``, the game seen from chef ``i``);
* ``action_space(agent)``: ``Discrete(6)`` (``core.sim.constants.Action``);
* rewards: the team's sparse reward, the same to both chefs (Overcooked is cooperative); each agent's info has its
  own part, ``sparse_reward`` and ``shaped_reward``;
* ``terminations`` are always false; ``truncations`` are true for both at the horizon, after which ``agents`` is
  empty and ``step`` raises ``gymnasium.error.ResetNeeded`` until ``reset``;
* ``reset(seed, options)``: ``options={"state": d}`` starts from an overcooked_ai state dict (or ``OvercookedState``
  or one-game ``State``), as the gymnasium env. PettingZoo's API test passes arbitrary options, so other keys are
  ignored with a warning;
* ``state()``: the global state, both chefs' encodings ``(2, 26, H, W)`` (``state_space``); ``state_dict()`` the
  overcooked_ai state dict; ``render()`` text with ``render_mode="ansi"``.

PettingZoo has no registry; its convention is a module-level constructor, as here: ``parallel_env(layout=...,
horizon=...)`` (and ``env(...)``, the same game through PettingZoo's AEC wrapper).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from core.errors import Refused
from core.sim.constants import NUM_ACTIONS, NUM_CHEFS
from core.sim.env import RENDER_MODES, OvercookedEnv, observation_high, single_observation_space
from core.sim.layout import Layout
from core.sim.state import State

AGENTS = tuple(f"chef_{i}" for i in range(NUM_CHEFS))
ENV_NAME = "batlab_overcooked_v0"


class OvercookedParallelEnv(ParallelEnv):
    """One Overcooked game with a PettingZoo agent per chef; see the module docstring for the contract."""

    metadata: ClassVar[dict[str, Any]] = {"name": ENV_NAME, "render_modes": RENDER_MODES, "is_parallelizable": True}

    def __init__(self, layout: Layout | str = "coordination_ring", horizon: int = 400, render_mode: str | None = None):
        self._game = OvercookedEnv(layout, horizon, render_mode=render_mode)
        self.layout = self._game.layout
        self.horizon = self._game.horizon
        self.render_mode = render_mode
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        high = observation_high(self.layout)[0]
        self._observation_space = spaces.Box(low=np.zeros_like(high), high=high, dtype=np.uint8)
        self._action_space = spaces.Discrete(NUM_ACTIONS)
        self.observation_spaces = dict.fromkeys(AGENTS, self._observation_space)
        self.action_spaces = dict.fromkeys(AGENTS, self._action_space)
        self.state_space = single_observation_space(self.layout)
        self._obs: np.ndarray | None = None

    # The same space object every call (PettingZoo's API test checks it: seeding a copy would be lost).
    def observation_space(self, agent: str) -> spaces.Box:
        self._check_agent(agent)
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Discrete:
        self._check_agent(agent)
        return self._action_space

    def _check_agent(self, agent: Any) -> None:
        if agent not in AGENTS:
            raise Refused(f"unknown agent {agent!r}; the agents are {list(AGENTS)}")

    # ------------------------------------------------------------------ reset / step

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start a game (the standard start, or ``options["state"]``); returns per-agent observations and infos."""
        game_options = None
        if options is not None:
            if not isinstance(options, Mapping):
                raise Refused(f"options must be a dict, got {type(options).__name__}")
            ignored = sorted(set(options) - {"state"})
            if ignored:
                warnings.warn(f"reset option(s) {ignored} ignored; supported: 'state'", stacklevel=2)
            if "state" in options:
                game_options = {"state": options["state"]}
        obs, _ = self._game.reset(seed=seed, options=game_options)  # validates before anything changes
        self._obs = obs
        self.agents = list(AGENTS)
        return self._split(obs), {agent: {} for agent in AGENTS}

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """One joint step; ``actions`` maps each live agent to an action in 0..5."""
        if not self.agents:
            raise ResetNeeded("no live agents (the game reached its horizon, or was never reset); call reset()")
        if not isinstance(actions, Mapping):
            raise Refused(f"actions must be a dict from agent to action, got {type(actions).__name__}")
        if set(actions) != set(AGENTS):
            raise Refused(f"actions must name both agents {list(AGENTS)}, got {sorted(map(str, actions))}")
        joint = []
        for agent in AGENTS:
            action = actions[agent]
            value = np.asarray(action)
            if value.shape != () or value.dtype.kind not in "iu" or not 0 <= int(value) < NUM_ACTIONS:
                raise Refused(f"{agent}: an action is an integer in 0..{NUM_ACTIONS - 1}, got {action!r}")
            joint.append(int(value))
        obs, reward, terminated, truncated, info = self._game.step(np.array(joint, dtype=np.int64))
        self._obs = obs
        observations = self._split(obs)
        rewards = dict.fromkeys(AGENTS, reward)
        terminations = dict.fromkeys(AGENTS, terminated)
        truncations = dict.fromkeys(AGENTS, truncated)
        infos = {
            agent: {
                "sparse_reward": float(info["sparse_reward_by_agent"][i]),
                "shaped_reward": float(info["shaped_reward_by_agent"][i]),
            }
            for i, agent in enumerate(AGENTS)
        }
        if terminated or truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def _split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return {agent: obs[i] for i, agent in enumerate(AGENTS)}

    # ------------------------------------------------------------------ global state, rendering

    def state(self) -> np.ndarray:
        """Both chefs' encodings ``(2, 26, H, W)`` ``uint8`` (``state_space``): lossless, so the whole game."""
        if self._obs is None:
            raise ResetNeeded("call reset() before state()")
        return self._obs.copy()

    def state_dict(self) -> dict[str, Any]:
        """The current game as an overcooked_ai state dict."""
        return self._game.state_dict()

    @property
    def game_state(self) -> State:
        """The current game as a one-game batched ``State`` (read-only)."""
        return self._game.state

    def render(self) -> str | None:
        """With ``render_mode="ansi"``, a text picture of the kitchen; otherwise ``None``."""
        return self._game.render()

    def close(self) -> None:
        pass


def parallel_env(
    layout: Layout | str = "coordination_ring", horizon: int = 400, render_mode: str | None = None
) -> OvercookedParallelEnv:
    """PettingZoo's conventional constructor of the parallel env."""
    return OvercookedParallelEnv(layout=layout, horizon=horizon, render_mode=render_mode)


def env(layout: Layout | str = "coordination_ring", horizon: int = 400, render_mode: str | None = None):
    """The same game as a PettingZoo ``AECEnv`` (chefs act in turn; the joint step runs once both have acted)."""
    return parallel_to_aec(parallel_env(layout=layout, horizon=horizon, render_mode=render_mode))


__all__ = ["AGENTS", "ENV_NAME", "OvercookedParallelEnv", "env", "parallel_env"]
