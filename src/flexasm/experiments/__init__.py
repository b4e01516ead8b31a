"""Reproductions of the publications' experiments (simulated) and benchmarks."""
