"""Analytic controllers for formation-env."""
