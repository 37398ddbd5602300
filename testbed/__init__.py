"""Closed-loop testbed for parallel autonomy at urban intersections."""

__version__ = "0.1.0"
