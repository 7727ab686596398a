"""Grasp State Predictor (paper §III-C): a fixed echo state network and per-object readouts."""
