"""Rays, shafts, the hidden test, patch subdivision."""
