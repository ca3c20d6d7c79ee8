"""The planar arm's analytic energy, what analytic Settling and the planner descend:

    E = collision / n * sum_{u, link, disc} max(0, margin - d_ulk)^2 + smooth * (W - 1) * sum_w |q_{w+1} - q_w|^2
      + limits * sum_{w, j} max(0, |q_wj| - limit_j)^2

with u over the path's configurations at n = ``substeps`` per segment and d_ulk the clearance of link l at u from
disc k (``core.link_clearances``). ``margin`` exceeds the judge's clearance, so a path at rest in the energy's
basin clears the discs. The gradient is autograd's (``Energy``).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from settling.energies.base import Energy, split_terms
from settling.errors import require
from settling.tasks.arm.core import ArmGeometry, densify, link_clearances


@dataclass
class EnergyConfig:
    collision: float = 1000.0    # weight of the discs' barrier
    margin: float = 0.05         # the barrier acts on clearances below this (the judge needs task.clearance)
    smooth: float = 1.0          # weight of the tension
    limits: float = 1000.0       # weight of the squared excess beyond the joint limits
    substeps: int = 4            # configurations per segment the barrier reads

    def __post_init__(self):
        for key in ("collision", "margin", "smooth", "limits"):
            require(getattr(self, key) >= 0, key, ">= 0", getattr(self, key))
        require(self.substeps >= 1, "substeps", ">= 1", self.substeps)


class ArmEnergy(Energy):
    """The analytic energy of a state (B, (W - 2) 3) in an ``ArmContext``; its parts are 'constraint' (the
    barrier and the limits) and 'quality' (the tension)."""

    def __init__(self, g: ArmGeometry, e: EnergyConfig):
        super().__init__()
        self.g, self.e = g, e
        self.margin = float(e.margin)

    def clearances(self, state, ctx) -> torch.Tensor:
        """(B, M, 3, K) the links' clearances at the configurations the barrier reads."""
        q = densify(ctx.path(state), self.e.substeps)
        return link_clearances(q, self.g.links, ctx.centres.to(q), ctx.radii.to(q), ctx.mask)

    def nearest(self, state, ctx) -> torch.Tensor:
        """(B,) the smallest clearance along the path."""
        return self.clearances(state, ctx).flatten(1).amin(1)

    def part_energy(self, state, ctx, part: str) -> torch.Tensor:
        q = ctx.path(state)
        if part == "quality":
            return self.e.smooth * (q.shape[1] - 1) * torch.diff(q, dim=1).pow(2).sum((1, 2))
        over = (q.abs() - torch.as_tensor(self.g.limits, dtype=q.dtype)).clamp(min=0)
        barrier = (self.margin - self.clearances(state, ctx)).clamp(min=0).pow(2).flatten(1).sum(1)
        return self.e.collision / self.e.substeps * barrier + self.e.limits * over.pow(2).sum((1, 2))

    def forward(self, state, ctx) -> torch.Tensor:
        return self.part_energy(state, ctx, "constraint") + self.part_energy(state, ctx, "quality")

    def terms(self) -> dict:
        return split_terms(self)
