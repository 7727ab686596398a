"""Evaluation protocols of the paper (§IV): supervisor, predictor, stability."""
