"""Object-centric robot skills (issue: Adaptive insertion skills). Not built yet."""
