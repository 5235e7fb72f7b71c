"""The percentile every report of the project uses (the API's latency, the
evaluations, the benchmarks), so that a p95 means one thing everywhere."""

from __future__ import annotations

import math
from collections.abc import Iterable


def percentile(values: Iterable[float], q: float) -> float | None:
    """The ``q``-th percentile (q in 0..100) by linear interpolation between the
    closest ranks, as numpy's default; None when there are no values."""
    s = sorted(float(v) for v in values)
    if not s:
        return None
    if not 0.0 <= q <= 100.0:
        raise ValueError(f"percentile {q} is not in 0..100")
    k = (len(s) - 1) * q / 100.0
    lo, hi = math.floor(k), math.ceil(k)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)
