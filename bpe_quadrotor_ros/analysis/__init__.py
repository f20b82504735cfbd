"""Offline analysis: the simulate command, plots, benchmarks and the docs they regenerate (matplotlib allowed)."""
