"""Particle filter for contact sensing (issue: Tactile particle filter). Not built yet."""
