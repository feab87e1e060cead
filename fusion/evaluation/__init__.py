"""Evaluation: metrics against ground truth, policy comparisons and the paper's experiments."""
