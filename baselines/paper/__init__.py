"""Reproduction of the paper: two-robot analysis, Filippov solutions, Sec. 5 runs."""
