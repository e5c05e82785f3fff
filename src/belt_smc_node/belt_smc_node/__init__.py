"""Sliding-mode controller node (belt_smc), the baseline of the paper, as a lifecycle node."""
