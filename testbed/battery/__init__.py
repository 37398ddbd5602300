"""Scenario batteries: running many episodes, one process each, and their statistics."""
