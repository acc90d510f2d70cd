"""Synthetic worlds with ground truth, simulated users, crowd scenarios, evaluation and benchmarks."""
