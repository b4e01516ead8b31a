"""Reproductions of the publications' experiments. Not built yet."""
