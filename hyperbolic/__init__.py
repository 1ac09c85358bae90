"""Lorentz-model geometry, the hyperbolic auto-encoder and its losses (depends on torch only)."""
