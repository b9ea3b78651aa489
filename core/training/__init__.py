"""Training: the one PPO implementation (rollouts, GAE, clipped update) and the SP / FCP trainers built on it."""
