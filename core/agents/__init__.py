"""Agents: the paper's actor-critic network, policy helpers and checkpoint I/O."""
