"""The environmental-state attack engine (Wang & Liu, "Attacks"): first-order scores of every unit perturbation of
the start state, their combination into adversarial start states, the paper's baselines and the ground truth."""
