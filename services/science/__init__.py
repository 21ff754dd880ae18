"""Experiments, their statistics and parameter sweeps: many runs turned into the paper's tables."""
