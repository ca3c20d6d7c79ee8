"""Analytic consistency energies of paths, each with its closed-form gradient.

Every energy is an ``nn.Module`` called as ``energy(state, context) -> (B,)``. An energy may also
implement ``energy_and_grad(state, context) -> ((B,), (B, D))``; the base class falls back to
autograd, so a learned critic only needs ``forward``. The operator uses whichever is available.

Waypoint energies are written on the (B, N, 2) path and reach the state through the state
space's linear ``decode`` / ``pullback`` pair (see ``settling.states``).
"""
from __future__ import annotations

import torch

from settling.energies.base import Energy
from settling.states import StateSpace

PAPER_ENERGY_RADIUS = 0.30   # the paper task's barrier radius: obstacle radius 0.25 + a 0.05 safety margin


class WaypointEnergy(Energy):
    """An energy of the decoded path, written on its columns x, y (each (B, N) or broadcastable).

    Subclasses implement ``xy_energy`` (differentiable; autograd checks it) and
    ``xy_energy_and_grad`` (closed form). ``need_gx=False`` lets them skip the x gradient when the
    state space holds x fixed (the spline), which halves the work of the hot loop.
    """

    def __init__(self, space: StateSpace, weight: float):
        super().__init__()
        self.space = space
        self.weight = float(weight)

    def xy_energy(self, x, y, context):  # -> (B,)
        raise NotImplementedError

    def xy_energy_and_grad(self, x, y, context, need_gx=True):  # -> (B,), (B, N) or None, (B, N)
        raise NotImplementedError

    def forward(self, state, context):
        x, y = self.space.decode_xy(state)
        return self.xy_energy(x, y, context)

    def energy_and_grad(self, state, context):
        x, y = self.space.decode_xy(state)
        need_gx = not self.space.fixed_x
        energy, gx, gy = self.xy_energy_and_grad(x, y, context, need_gx)
        return energy, self.space.pullback_xy(gx if need_gx else None, gy)


class ObstacleBarrier(WaypointEnergy):
    """weight * sum over waypoints and obstacles of relu(radius - d)^2, d = sqrt(|p - c|^2 + eps).

    One pass per obstacle over (B, N) columns: K is small, and reductions over a size-2 axis
    are slow, so nothing here builds a (B, N, K, 2) tensor.
    """

    def __init__(self, space: StateSpace, weight: float = 80.0, radius: float = PAPER_ENERGY_RADIUS, eps: float = 1e-8,
                 margin: float = 0.05):
        super().__init__(space, weight)
        self.radius, self.eps, self.margin = float(radius), float(eps), float(margin)

    def radius_of(self, context, k):
        """The radius the barrier acts on: ``radius`` for every obstacle, or, when the context carries
        per-obstacle ``radii`` (B, K) and a ``mask`` (B, K) of real obstacles, radii + margin on real
        obstacles and 0 (no barrier) on padding."""
        radii = getattr(context, "radii", None)
        if radii is None:
            return self.radius
        return ((radii[:, k:k + 1] + self.margin) * context.mask[:, k:k + 1])           # (B, 1)

    def _distances(self, x, y, context):
        centres = context.centres
        for k in range(centres.shape[1]):
            dx = x - centres[:, k, 0:1]                                      # (B, N)
            dy = y - centres[:, k, 1:2]                                      # (B, N)
            yield self.radius_of(context, k), dx, dy, torch.addcmul(dx * dx + self.eps, dy, dy).sqrt_()

    def xy_energy(self, x, y, context):
        total = 0.0
        for r, _, _, d in self._distances(x, y, context):
            total = total + torch.relu(r - d).pow(2).sum(1)
        return self.weight * total

    def max_term(self, state, context) -> torch.Tensor:
        """(B,) the largest single (waypoint, obstacle) term weight * relu(radius - d)^2: 0 where the path keeps
        the barrier's radius from every obstacle (a multi-start's ``select: [max_term]``)."""
        x, y = self.space.decode_xy(state)
        worst = torch.zeros(y.shape[0], dtype=y.dtype, device=y.device)
        for r, _, _, d in self._distances(x, y, context):
            worst = torch.maximum(worst, torch.relu(r - d).pow(2).amax(1))
        return self.weight * worst

    def xy_energy_and_grad(self, x, y, context, need_gx=True):
        energy, gx, gy = 0.0, None, None
        for r, dx, dy, d in self._distances(x, y, context):
            pen = torch.sub(r, d).clamp_min_(0.0)                            # (B, N) relu(r - d)
            energy = energy + torch.linalg.vecdot(pen, pen)                   # (B,)
            coef = pen.div_(d)                                                # -dE/dd / (2 w) per unit offset
            gy = coef * dy if gy is None else gy.addcmul_(coef, dy)
            if need_gx:
                dx = dx.expand_as(dy)
                gx = coef * dx if gx is None else gx.addcmul_(coef, dx)
        scale = -2.0 * self.weight
        return self.weight * energy, (gx.mul_(scale) if need_gx else None), gy.mul_(scale)


class Endpoint(WaypointEnergy):
    """weight * (|s[0] - start|^2 + |s[-1] - goal|^2)."""

    def __init__(self, space: StateSpace, weight: float, start, goal):
        super().__init__(space, weight)
        self.start, self.goal = tuple(map(float, start)), tuple(map(float, goal))

    def xy_energy(self, x, y, context):
        x = x.expand_as(y)
        (sx, sy), (gx_, gy_) = self.start, self.goal
        return self.weight * ((x[:, 0] - sx) ** 2 + (y[:, 0] - sy) ** 2 + (x[:, -1] - gx_) ** 2 + (y[:, -1] - gy_) ** 2)

    def xy_energy_and_grad(self, x, y, context, need_gx=True):
        x = x.expand_as(y)
        (sx, sy), (tx, ty) = self.start, self.goal
        ex0, ey0, ex1, ey1 = x[:, 0] - sx, y[:, 0] - sy, x[:, -1] - tx, y[:, -1] - ty
        energy = self.weight * (ex0 * ex0 + ey0 * ey0 + ex1 * ex1 + ey1 * ey1)
        gy = torch.zeros_like(y)
        gy[:, 0], gy[:, -1] = 2.0 * self.weight * ey0, 2.0 * self.weight * ey1
        gx = None
        if need_gx:
            gx = torch.zeros_like(y)
            gx[:, 0], gx[:, -1] = 2.0 * self.weight * ex0, 2.0 * self.weight * ex1
        return energy, gx, gy


def second_differences(v: torch.Tensor) -> torch.Tensor:
    """(B, N-2): d2[j] = v[j+2] - 2 v[j+1] + v[j] along the last axis."""
    return v[..., 2:] - 2.0 * v[..., 1:-1] + v[..., :-2]


class Smoothness(WaypointEnergy):
    """weight * sum |d2|^2, with its exact gradient 2 w (d2[i-2] - 2 d2[i-1] + d2[i])."""

    def xy_energy(self, x, y, context):
        return self.weight * (second_differences(x).pow(2).sum(-1) + second_differences(y).pow(2).sum(-1))

    def column_grad(self, v):
        d2 = second_differences(v)                                            # (B, N-2)
        g = torch.zeros_like(v)
        g[..., 2:] += d2
        g[..., 1:-1] -= 2.0 * d2
        g[..., :-2] += d2
        return 2.0 * self.weight * g

    def xy_energy_and_grad(self, x, y, context, need_gx=True):
        x = x.expand_as(y)
        return self.xy_energy(x, y, context), (self.column_grad(x) if need_gx else None), self.column_grad(y)


class Tension(WaypointEnergy):
    """weight * (N - 1) * sum |p[i+1] - p[i]|^2: the discrete Dirichlet energy of the path.

    The factor N - 1 makes it resolution-free (a straight path of length L has energy L^2), and by
    Cauchy-Schwarz it bounds the squared path length from above, with equality for evenly spaced
    waypoints on a straight line: it is the smooth stand-in for path length.
    """

    def xy_energy(self, x, y, context):
        x = x.expand_as(y)
        n1 = y.shape[-1] - 1
        return self.weight * n1 * (torch.diff(x, dim=-1).pow(2).sum(-1) + torch.diff(y, dim=-1).pow(2).sum(-1))

    def column_grad(self, v):
        d = torch.diff(v, dim=-1)                                             # (B, N-1)
        g = torch.zeros_like(v)
        g[..., 1:] += d
        g[..., :-1] -= d
        return 2.0 * self.weight * (v.shape[-1] - 1) * g

    def xy_energy_and_grad(self, x, y, context, need_gx=True):
        x = x.expand_as(y)
        return self.xy_energy(x, y, context), (self.column_grad(x) if need_gx else None), self.column_grad(y)


class ReleasedSmoothness(Smoothness):
    """The released direct-descent smoothness term, kept for fidelity: NOT a gradient.

    Its energy is the same ``weight * sum |d2|^2``, but the update it returns is the released
    stencil, shifted by one waypoint: r[0] = r[N-1] = 0 and, for i = 1..N-2,
    r[i] = d2[i-1] - 2 d2[i-2] + d2[i-3], with d2 indices outside 0..N-4 read as zero (so the last
    second difference is never read). The update is 2 w r. See docs/protocol.md.
    """

    def column_grad(self, v):
        d2 = second_differences(v)[..., :-1]                                  # (B, N-3): d2[0..N-4]
        r = torch.zeros_like(v)
        n = v.shape[-1]
        # i = 1..N-2 reads d2[i-1] (valid for i <= N-3), d2[i-2] (i >= 2), d2[i-3] (i >= 3).
        r[..., 1:n - 2] += d2
        r[..., 2:n - 1] -= 2.0 * d2[..., : n - 3]
        r[..., 3:n - 1] += d2[..., : n - 4]
        return 2.0 * self.weight * r
