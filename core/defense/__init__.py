"""Defenses (Wang & Liu, "Defenses"): BAT (supervised kick-start + PPO fine-tuning on mixed start states) and the
paper's baselines (Extra training, Diversified Start, RADIAL-PPO), all run through one job API (``jobs.run``)."""
