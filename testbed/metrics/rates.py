"""Rates with confidence intervals: one schema for every rate the testbed reports.

A rate is ``{"value", "low", "high", "n", "k"}``: ``k`` of ``n``, its value ``k / n`` and
the 95 % Wilson score interval ``[low, high]`` (all three None when ``n`` is 0).

>>> rate(8, 10)
{'value': 0.8, 'low': 0.490162, 'high': 0.943318, 'n': 10, 'k': 8}
>>> rate(0, 0)["value"] is None
True
"""

from __future__ import annotations

import math
from typing import Any


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion k/n ((0, 1) when n is 0)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def rate(k: int, n: int, digits: int = 6) -> dict[str, Any]:
    """``k`` of ``n`` with its 95 % Wilson interval, rounded to ``digits``."""
    lo, hi = wilson(k, n)
    return {"value": round(k / n, digits) if n else None,
            "low": round(lo, digits) if n else None,
            "high": round(hi, digits) if n else None, "n": int(n), "k": int(k)}


def is_rate(value: object) -> bool:
    """Whether ``value`` is a rate of this schema."""
    return isinstance(value, dict) and {"value", "low", "high", "n", "k"} <= set(value)


def percent(r: dict[str, Any], digits: int = 0) -> str:
    """``80% (8/10) [49-94]``, or ``-`` without a value."""
    if r.get("value") is None:
        return "-"
    return (f"{100 * r['value']:.{digits}f}% ({r['k']}/{r['n']}) "
            f"[{100 * r['low']:.0f}-{100 * r['high']:.0f}]")
