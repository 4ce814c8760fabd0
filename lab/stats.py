"""Summary statistics of measured samples, shared by the peers and the benchmarks."""

from __future__ import annotations

import math
from collections.abc import Iterable


def percentile(values: Iterable[float], q: float) -> float:
    """The ``q``-quantile (0..1) of ``values``, by linear interpolation between closest ranks.

    The unit is that of the values. Interpolation (numpy's default, "linear") rather than
    the nearest rank: a p99 of a few hundred samples then moves smoothly with the data.

    :raises ValueError: without values, or for ``q`` outside 0..1
    """
    if not 0.0 <= q <= 1.0:  # NaN fails the comparison too
        msg = f"q must lie in 0..1, got {q}"
        raise ValueError(msg)
    ordered = sorted(values)
    if not ordered:
        msg = "no samples"
        raise ValueError(msg)
    pos = q * (len(ordered) - 1)
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)
