"""Integrators and the one step driver: explicit and implicit cores, constraints, substeps."""
