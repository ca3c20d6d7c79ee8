"""The planar arm: three links from a fixed base, a path of joint configurations from a start to a goal among K
discs, and the one validity rule every method is scored by.

A context holds the start and the goal (3 joint angles each) and K discs (centre, radius), padded to ``k_max``
slots (a ``mask`` marks the real ones). A path has ``waypoints`` configurations, the start first and the goal
last; its state is the deviation of the free ones from the straight joint-space line (``settling.tasks.joints``).

Validity (``judge``): every configuration of the path, the waypoints and ``substeps`` - 1 configurations evenly
between each pair, keeps every link (a segment of the plane) ``clearance`` away from every disc's edge, and every
joint within its limits. Every context is drawn so that the straight joint-space line fails it: the arm must go
round the discs, and it may do so in several ways (the elbow up or down, the base turning one way or the other):
the mean of two valid paths is often invalid. Links are lines, so two links never collide with each other.

Evaluation context seed ``i`` is ``numpy.random.default_rng(i)``; training contexts come from the training stream
(``settling.tasks.base.training_rng``), so the two never coincide.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np
import torch

from settling.context import BatchedContext
from settling.errors import require
from settling.tasks.joints import JointPathContext

JOINTS = 3
TOKEN = 4              # a disc's token: x, y, r, mask


@dataclass
class ArmGeometry:
    """The arm, its discs, and what a valid path is."""

    links: List[float] = field(default_factory=lambda: [0.45, 0.35, 0.25])    # link lengths from the base out
    limits: List[float] = field(default_factory=lambda: [3.0, 2.6, 2.6])      # |q_j| <= limits[j] (rad)
    k_max: int = 8                     # disc slots of a context (the most discs any context may have)
    waypoints: int = 12                # W, the start and the goal included
    disc_distance: List[float] = field(default_factory=lambda: [0.6, 1.0])   # centres' distance from the base
    radius_range: List[float] = field(default_factory=lambda: [0.06, 0.12])   # disc radii
    min_gap: float = 0.05              # discs never overlap: edge-to-edge distance >= min_gap
    clearance: float = 0.01            # validity: every link clears every disc's edge by this much
    substeps: int = 8                  # configurations per segment the judge checks (the waypoints and between)
    end_clearance: float = 0.05        # the start and the goal clear every disc by this much
    max_tries: int = 2000              # rejection-sampling attempts per context

    def __post_init__(self):
        require(len(self.links) == JOINTS and all(v > 0 for v in self.links), "links", "3 lengths > 0", self.links)
        require(len(self.limits) == JOINTS and all(0 < v <= math.pi for v in self.limits), "limits",
                "3 values in (0, pi]", self.limits)
        require(self.k_max >= 1, "k_max", ">= 1", self.k_max)
        require(self.waypoints >= 4, "waypoints", ">= 4", self.waypoints)
        lo, hi = self.disc_distance
        require(0 <= lo < hi, "disc_distance", "[lo, hi] with 0 <= lo < hi", self.disc_distance)
        require(0 < self.radius_range[0] <= self.radius_range[1], "radius_range", "[lo, hi] with 0 < lo <= hi",
                self.radius_range)
        require(self.clearance >= 0, "clearance", ">= 0", self.clearance)
        require(self.substeps >= 1, "substeps", ">= 1", self.substeps)
        require(self.max_tries >= 1, "max_tries", ">= 1", self.max_tries)


@dataclass(frozen=True)
class ArmContext(JointPathContext, BatchedContext):
    """B contexts: ``seeds`` name them, start and goal (B, 3), discs (B, k_max, 2) and radii, mask (B, k_max)."""

    seeds: torch.Tensor
    start: torch.Tensor
    goal: torch.Tensor
    centres: torch.Tensor
    radii: torch.Tensor
    mask: torch.Tensor                 # (B, k_max) bool
    waypoints: int = 12
    anchor: Optional[torch.Tensor] = None

    def features(self) -> torch.Tensor:
        """(B, 6 + 4 k_max): the start and the goal, then one token [x, y, r, 1] per disc (padding all zero)."""
        m = self.mask.to(self.start.dtype)[..., None]
        tok = torch.cat((self.centres, self.radii[..., None], torch.ones_like(m)), -1) * m
        return torch.cat((self.start, self.goal, tok.flatten(1)), 1)


def discs_from_features(feats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The inverse of the tokens of ``ArmContext.features``: centres (B, K, 2), radii (B, K), mask (B, K)."""
    o = feats[:, 2 * JOINTS:].reshape(feats.shape[0], -1, TOKEN)
    return o[..., :2], o[..., 2], o[..., 3] > 0


def forward_kinematics(q: torch.Tensor, links) -> torch.Tensor:
    """(..., 4, 2): the base, the two elbows and the tip of the arm at configurations q (..., 3)."""
    angle = torch.cumsum(q, -1)
    lengths = torch.as_tensor(links, dtype=q.dtype, device=q.device)
    steps = torch.stack((torch.cos(angle), torch.sin(angle)), -1) * lengths[:, None]
    return torch.cat((torch.zeros_like(steps[..., :1, :]), torch.cumsum(steps, -2)), -2)


def link_clearances(q: torch.Tensor, links, centres, radii, mask) -> torch.Tensor:
    """(B, M, 3, K'): the distance from each link (a segment) of the arm at configurations q (B, M, 3) to each disc's
    edge, over the K' disc slots some context of the batch uses; +inf at padded discs."""
    used = mask.any(0)
    if not bool(used.all()):                     # only the slots some context of the batch uses
        centres, radii, mask = centres[:, used], radii[:, used], mask[:, used]
    joints = forward_kinematics(q, links)                              # (B, M, 4, 2)
    a, b = joints[..., :-1, None, :], joints[..., 1:, None, :]          # (B, M, 3, 1, 2)
    c = centres[:, None, None]                                          # (B, 1, 1, K, 2)
    ab = b - a
    t = (((c - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp(min=1e-12)).clamp(0.0, 1.0)
    d = torch.sqrt(((a + t[..., None] * ab - c) ** 2).sum(-1) + 1e-18) - radii[:, None, None]
    return torch.where(mask[:, None, None], d, torch.full_like(d, float("inf")))


def densify(path: torch.Tensor, substeps: int) -> torch.Tensor:
    """(B, (W - 1) n + 1, 3): the waypoints and n - 1 configurations evenly between each pair."""
    if substeps == 1:
        return path
    t = torch.arange(substeps, dtype=path.dtype, device=path.device) / substeps
    seg = path[:, :-1, None] + t[:, None] * (path[:, 1:] - path[:, :-1])[:, :, None]      # (B, W - 1, n, 3)
    return torch.cat((seg.flatten(1, 2), path[:, -1:]), 1)


def judge(path: torch.Tensor, ctx: ArmContext, g: ArmGeometry) -> dict:
    """{'valid', 'in_limits', 'clearance' (the smallest), 'collision_intensity' (share of checked configurations
    in collision)} of paths (B, W, 3)."""
    q = densify(path, g.substeps)
    clear = link_clearances(q, g.links, ctx.centres, ctx.radii, ctx.mask).flatten(2).amin(2)    # (B, M)
    lim = torch.as_tensor(g.limits, dtype=path.dtype, device=path.device)
    in_limits = (path.abs() <= lim).flatten(1).all(1)
    finite = torch.isfinite(path).flatten(1).all(1)
    free = (clear >= g.clearance).all(1)
    return {"valid": free & in_limits & finite, "in_limits": in_limits, "clearance": clear.amin(1),
            "collision_intensity": (clear < g.clearance).double().mean(1)}


def mode_code(path: torch.Tensor, ctx: ArmContext) -> torch.Tensor:
    """(B,) int64 in 0..7: how a path goes round, at its middle waypoint: the base turned past the straight line's
    angle (bit 0), the elbow bent left (bit 1), the wrist bent left (bit 2)."""
    mid = path.shape[1] // 2
    q, line = path[:, mid], ctx.straight()[:, mid]
    bits = torch.stack((q[:, 0] > line[:, 0], q[:, 1] > 0, q[:, 2] > 0), 1).long()
    return (bits * torch.tensor([1, 2, 4], device=path.device)).sum(1)


def _draw(rng: np.random.Generator, k: int, g: ArmGeometry) -> Optional[tuple]:
    """One context with k discs, or None when its draw fails the rules (the caller draws again)."""
    lo, hi = g.disc_distance
    centres, radii = [], []
    for _ in range(k):
        for _ in range(50):
            rho, phi = math.sqrt(rng.uniform(lo * lo, hi * hi)), rng.uniform(-math.pi, math.pi)
            c, r = np.array([rho * math.cos(phi), rho * math.sin(phi)]), rng.uniform(*g.radius_range)
            if all(np.linalg.norm(c - c2) >= r + r2 + g.min_gap for c2, r2 in zip(centres, radii)):
                centres.append(c), radii.append(r)
                break
        else:
            return None
    lim = np.asarray(g.limits)
    start, goal = rng.uniform(-lim, lim), rng.uniform(-lim, lim)
    ctx = context_of([(start, goal, np.array(centres), np.array(radii))], [0], g)
    ends = torch.stack((ctx.start, ctx.goal), 1)
    if float(link_clearances(ends, g.links, ctx.centres, ctx.radii, ctx.mask).min()) < g.end_clearance:
        return None
    if bool(judge(ctx.straight(), ctx, g)["valid"][0]):        # the straight line must fail: the arm goes round
        return None
    return start, goal, np.array(centres), np.array(radii)


def draw_contexts(rngs, ks, seeds, g: ArmGeometry, dtype=torch.float64) -> ArmContext:
    """One context per generator of ``rngs``, with ks[i] discs, named ``seeds[i]``."""
    drawn = []
    for rng, k, seed in zip(rngs, ks, seeds):
        for _ in range(g.max_tries):
            if (d := _draw(rng, int(k), g)) is not None:
                drawn.append(d)
                break
        else:
            raise RuntimeError(f"arm: no context with K={k} found in {g.max_tries} draws (seed {seed}); "
                               f"fewer or smaller discs (task.radius_range) make one")
    return context_of(drawn, seeds, g, dtype)


def make_contexts(seeds, k: int, g: ArmGeometry, dtype=torch.float64) -> ArmContext:
    """The evaluation contexts ``seeds`` with K = k discs: seed i draws from ``default_rng(i)``."""
    require(1 <= k <= g.k_max, "K", f"in 1..k_max={g.k_max}", k)
    seeds = [int(s) for s in seeds]
    return draw_contexts([np.random.default_rng(s) for s in seeds], [k] * len(seeds), seeds, g, dtype)


def context_of(drawn: list, seeds, g: ArmGeometry, dtype=torch.float64) -> ArmContext:
    """An ArmContext of [(start, goal, centres (k, 2), radii (k,))], padded to ``k_max`` slots."""
    B, K = len(drawn), g.k_max
    centres, radii = np.zeros((B, K, 2)), np.zeros((B, K))
    centres[:] = 100.0                                                   # padding sits far away, radius 0
    mask = np.zeros((B, K), dtype=bool)
    for i, (_, _, c, r) in enumerate(drawn):
        centres[i, : len(r)], radii[i, : len(r)], mask[i, : len(r)] = c, r, True
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=dtype)          # noqa: E731
    return ArmContext(torch.as_tensor(np.asarray(seeds), dtype=torch.int64), t([d[0] for d in drawn]),
                      t([d[1] for d in drawn]), t(centres), t(radii), torch.from_numpy(mask), waypoints=g.waypoints)
