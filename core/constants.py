"""Fixed numbers that configuration defaults need, importable without torch: the evaluation protocol's size and the
paper's BAT kick-start hyperparameters (Wang & Liu, "Defenses")."""

DEFAULT_GAMES = 100
"""Games per start state of the evaluation protocol."""
DEFAULT_STEPS = 800
"""Steps per game of the evaluation protocol."""
BAT_TEMPERATURE = 1.5
"""The paper's distillation temperature T."""
BAT_ALPHA = 0.05
"""The paper's value slack alpha."""
BAT_BETA = 1.0
"""The paper's weight beta of L_p."""
