"""Black-box Python policies: ``module:callable`` entries that build a batlab ``Policy`` or an overcooked_ai ``Agent``.

Loading one imports the module and calls the callable, which runs the user's code, so it happens only when the
caller says so (``allow_code``: the CLI's ``--allow-code`` flag; the dashboard never does). The callable gets the
layout name and returns either a batlab ``Policy`` (core.agents.policy) or an overcooked_ai ``Agent`` (anything
with ``action(state)``; its ``actions(states, agent_indices)`` is used when present), which ``OvercookedAgentPolicy``
adapts: our batched state becomes overcooked_ai's ``OvercookedState`` through the state-dict interop, one agent per
chef. Such a policy has no logits: gradient attacks refuse it; random, search, ground truth and evaluation work.
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable
from typing import Any

import torch

from core.agents.policy import Policy, Sampler
from core.errors import Refused
from core.sim.constants import NUM_CHEFS
from core.sim.interop import state_to_dicts
from core.sim.layout import Layout
from core.sim.state import State

ENTRY = re.compile(r"^(?P<module>[A-Za-z_][\w.]*):(?P<attr>[A-Za-z_]\w*)$")


def resolve_entry(entry: str) -> Callable[..., Any]:
    """The callable named ``module:callable`` (imports the module: runs its code)."""
    match = ENTRY.match(entry)
    if not match:
        raise Refused(f"a Python policy is named 'module:callable' (e.g. 'my_agents:make_agent'), got {entry!r}")
    try:
        module = importlib.import_module(match["module"])
    except ImportError as error:
        raise Refused(f"cannot import {match['module']!r} for the Python policy {entry!r}: {error}") from error
    factory = getattr(module, match["attr"], None)
    if not callable(factory):
        raise Refused(f"{entry!r}: module {match['module']!r} has no callable {match['attr']!r}")
    return factory


def _action_indices() -> dict[Any, int]:
    try:
        from overcooked.mdp.actions import Action
    except ImportError as error:
        raise Refused("an overcooked_ai Agent needs the overcooked_ai package: pip install overcooked==0.2.1") from error
    return {action: index for index, action in enumerate(Action.INDEX_TO_ACTION)}


class OvercookedAgentPolicy:
    """One overcooked_ai ``Agent`` per chef behind batlab's ``Policy`` protocol (a black box: no logits)."""

    observes = False

    def __init__(self, agents: list[Any], layout: Layout) -> None:
        from overcooked.mdp.overcooked_mdp import OvercookedGridworld, OvercookedState

        self.agents, self.layout, self._state_class = agents, layout, OvercookedState
        self._indices = _action_indices()
        mdp = OvercookedGridworld.from_grid(list(layout.rows), {
            "start_all_orders": [{"ingredients": ["onion"] * 3}], "old_dynamics": True, "layout_name": layout.name})
        for index, agent in enumerate(agents):
            if hasattr(agent, "set_agent_index"):
                agent.set_agent_index(index)
            if hasattr(agent, "set_mdp"):
                agent.set_mdp(mdp)

    def check(self, layout: Layout) -> None:
        if layout.rows != self.layout.rows:
            raise Refused(f"this overcooked_ai agent was built for layout {self.layout.name!r}, not {layout.name!r}")

    def to(self, device: torch.device | str) -> OvercookedAgentPolicy:
        return self

    def reset(self) -> None:
        for agent in self.agents:
            if hasattr(agent, "reset"):
                agent.reset()

    def _chef_actions(self, index: int, states: list[Any]) -> list[Any]:
        agent = self.agents[index]
        if hasattr(agent, "actions"):
            return [pair[0] for pair in agent.actions(states, [index] * len(states))]
        return [agent.action(state)[0] for state in states]

    def act(self, state: State, obs: torch.Tensor | None = None, sample: Sampler | None = None) -> torch.Tensor:
        states = [self._state_class.from_dict(d) for d in state_to_dicts(self.layout, state)]
        columns = []
        for index in range(NUM_CHEFS):
            chosen = self._chef_actions(index, states)
            try:
                columns.append([self._indices[action] for action in chosen])
            except KeyError as error:
                raise Refused(f"the overcooked_ai agent of chef {index} returned {error.args[0]!r}, not an Action")
        return torch.tensor(columns, dtype=torch.long).T.contiguous().to(state.device)


def build_python_policy(entry: str, layout: Layout) -> Policy:
    """The policy ``entry`` builds for ``layout``: its batlab ``Policy`` or its overcooked_ai agents, adapted."""
    factory = resolve_entry(entry)
    built = factory(layout.name)
    if isinstance(built, Policy):
        built.check(layout)
        return built
    if hasattr(built, "action"):
        return OvercookedAgentPolicy([built, factory(layout.name)], layout)
    raise Refused(f"{entry!r} returned {type(built).__name__}, which is neither a batlab Policy (observes, check, "
                  "to, reset, act) nor an overcooked_ai Agent (action)")


def load_python_agent(sidecar: dict[str, Any], *, allow_code: bool) -> tuple[Policy, dict[str, Any]]:
    """(policy, sidecar) of a stored Python policy; refused unless the caller allows running its code."""
    entry = sidecar.get("entry", "?")
    if not allow_code:
        raise Refused(f"agent {sidecar.get('layout')}/{sidecar.get('name')} is the Python policy {entry!r}: loading "
                      "it runs its code, so it needs --allow-code (the CLI) and is never loaded by the dashboard")
    from core.sim.layouts import load_layout

    return build_python_policy(entry, load_layout(sidecar["layout"])), sidecar
