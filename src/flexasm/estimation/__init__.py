"""Particle filter for contact sensing: state spaces, propagation, tactile and visual likelihoods."""
