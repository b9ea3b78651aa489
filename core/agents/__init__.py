"""Agents: the Policy protocol and the one rollout loop, the paper's actor-critic network, the scripted chef pair and
checkpoint I/O."""
