"""Simulated front-steer base with a pan stereo head, and its synthetic stereo camera."""
