"""Learned controllers for formation-env."""
