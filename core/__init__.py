"""batlab core: simulator, agents, training, attack, defense and experiments (data flows in that order)."""

__version__ = "0.1.0"
