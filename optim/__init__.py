"""Predictive dynamics: transcription, costs, constraints, solve and reference trajectories."""
