"""Feedforward (DESIGN §4, §5, §8): trajectories, the exact reference, the canonical form, model compensation, the multirate PTC and the single-rate baselines, each design beside its system."""
