"""How the tables write numbers, and the significance level their verdicts use."""

from __future__ import annotations

import math

ALPHA = 0.05
"""The significance level of every verdict's tests."""


def significant(x: float, digits: int = 3) -> str:
    """``x`` to ``digits`` significant digits; ``--`` when it is not finite."""
    return "--" if not math.isfinite(x) else f"{x:.{digits}g}"


def interval(p: float, low: float, high: float) -> str:
    """A probability with its CI, ``0.62 [0.40, 0.80]``; ``--`` when undefined."""
    return "--" if math.isnan(p) else f"{p:.2f} [{low:.2f}, {high:.2f}]"


def pm(mean: float, half: float) -> str:
    """A mean and its CI half-width, ``12.3 ± 4.5``; ``--`` when undefined."""
    return "--" if math.isnan(mean) else f"{mean:.1f} ± {half:.1f}"
