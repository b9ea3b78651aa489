"""Black-box Python policies for the import tests: batlab's scripted planner behind overcooked_ai's Agent interface.

overcooked_ai's ``Agent`` (overcooked_ai_py.agents.agent) has ``action(state) -> (action, info)``, a batched
``actions(states, agent_indices)``, ``set_agent_index``, ``set_mdp`` and ``reset``; the reference package installed
here (overcooked==0.2.1) ships the MDP but not the agents module, so this class has the same interface without the
base class. batlab's adapter (core.agents.imports.python_policy) relies on that interface only.
"""

from __future__ import annotations

from overcooked.mdp.actions import Action

from core.agents.scripted import ScriptedPair
from core.sim.interop import state_from_dicts
from core.sim.layouts import load_layout


class ScriptedOvercookedAgent:
    """One chef of batlab's scripted pair, reading overcooked_ai ``OvercookedState``s."""

    def __init__(self, layout_name: str) -> None:
        self.layout = load_layout(layout_name)
        self.pair = ScriptedPair(self.layout)
        self.agent_index = 0
        self.mdp = None

    def set_agent_index(self, index: int) -> None:
        self.agent_index = index

    def set_mdp(self, mdp) -> None:
        self.mdp = mdp

    def reset(self) -> None:
        self.pair.reset()

    def actions(self, states, agent_indices):
        joint = self.pair.act(state_from_dicts(self.layout, [s.to_dict() for s in states]))
        return [(Action.INDEX_TO_ACTION[int(joint[b, i])], {}) for b, i in enumerate(agent_indices)]

    def action(self, state):
        return self.actions([state], [self.agent_index])[0]


def make_scripted_agent(layout_name: str) -> ScriptedOvercookedAgent:
    return ScriptedOvercookedAgent(layout_name)


def make_broken_agent(layout_name: str):
    """Returns something that is neither a batlab Policy nor an overcooked_ai Agent."""
    return 42


class UniformLogits:
    """A batlab LogitsPolicy that is no torch module: equal logits for every action (it still has a gradient path)."""

    observes = True

    def check(self, layout) -> None:
        """Plays any layout."""

    def to(self, device):
        return self

    def reset(self) -> None:
        """Nothing to forget."""

    def logits(self, obs):
        return obs.float().flatten(1)[:, :6] * 0.0

    def act(self, state, obs, sample):
        from core.agents.policy import act_from_logits

        return act_from_logits(self, obs, sample)


def make_uniform_policy(layout_name: str) -> UniformLogits:
    return UniformLogits()
