"""Perturbation node: motor noise, transition noise and causal-confusion nuisances."""
