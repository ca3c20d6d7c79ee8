"""Planar paths among circular obstacles: what the paper's task and slalom share.

Both tasks run a path of waypoints from START to GOAL past circular obstacles, and both score it by
the paper's one validity rule: every waypoint clears every obstacle's edge by ``clearance``. The
obstacle radius is a number (the paper's task: every obstacle 0.25) or a (B, K) tensor with a
``mask`` of the real obstacles (slalom: padding is never an obstacle).
"""
from __future__ import annotations

from typing import Optional

import torch

START = (-1.0, 0.0)
GOAL = (1.0, 0.0)


def clearances(waypoints: torch.Tensor, centres: torch.Tensor, radius, mask: Optional[torch.Tensor] = None):
    """(B, N, K) distance from every waypoint (B, N, 2) to every obstacle edge (centres (B, K, 2));
    +inf where ``mask`` (B, K) marks padding."""
    d = torch.linalg.vector_norm(waypoints[:, :, None, :] - centres[:, None, :, :], dim=-1)
    d = d - (radius if isinstance(radius, float) else radius[:, None])
    return d if mask is None else torch.where(mask[:, None] > 0, d, torch.full_like(d, float("inf")))


def is_valid(clear: torch.Tensor, waypoints: torch.Tensor, clearance: float) -> torch.Tensor:
    """(B,) bool: every clearance (B, N, K) is at least ``clearance`` and every coordinate is finite
    (a NaN compares False, so a diverged path is never valid)."""
    return (clear >= clearance).flatten(1).all(1) & torch.isfinite(waypoints).flatten(1).all(1)


def smoothness(waypoints: torch.Tensor) -> torch.Tensor:
    """(B,) mean over the (N-2, 2) second differences s[i+2] - 2 s[i+1] + s[i], squared (the paper's metric)."""
    d2 = waypoints[:, 2:] - 2.0 * waypoints[:, 1:-1] + waypoints[:, :-2]
    return d2.pow(2).flatten(1).mean(1)


def path_length(waypoints: torch.Tensor) -> torch.Tensor:
    """(B,) polyline length."""
    return torch.linalg.vector_norm(torch.diff(waypoints, dim=1), dim=-1).sum(1)
