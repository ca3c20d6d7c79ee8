"""Small statistics shared by the tasks and reports."""
from __future__ import annotations

import math

import numpy as np
import torch


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials (95% by default)."""
    if n <= 0:
        raise ValueError("Wilson interval needs n > 0")
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # Exact ends at k = 0 and k = n (the formula gives them up to rounding).
    return (0.0 if k == 0 else max(0.0, centre - half)), (1.0 if k == n else min(1.0, centre + half))


def quantiles(x: torch.Tensor, qs=(50, 90)) -> dict:
    """{'p50': ..., 'p90': ...} of the finite entries of ``x`` (None where there are none)."""
    x = x[torch.isfinite(x)].double().cpu().numpy()
    if x.size == 0:
        return {f"p{q}": None for q in qs}
    return {f"p{q}": float(np.percentile(x, q)) for q in qs}


def mcnemar_exact(b: int, c: int) -> float:
    """The exact two-sided McNemar p-value of paired verdicts: ``b`` pairs where only the first method succeeds,
    ``c`` where only the second does (a binomial test of b against b + c at 1/2; 1.0 when b + c = 0)."""
    if b < 0 or c < 0:
        raise ValueError(f"McNemar counts must be >= 0, got {b}, {c}")
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(b, c) + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)
