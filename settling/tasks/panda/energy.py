"""The Panda task's analytic energy on a joint-space path, and its batched context.

The state is the path's W - 2 free waypoints (W x 7 joint angles with the start and the goal fixed by the
context), flattened to (B, (W - 2) * 7). The energy of a path q_0 .. q_{W-1}:

    E = collision * sum_{w, sphere, primitive} max(0, margin - (d(c_ws, primitive) - r_s))^2
      + smooth * (W - 1) * sum_w |q_{w+1} - q_w|^2
      + limits * sum_{w, j} (max(0, q_wj - upper_j) + max(0, lower_j - q_wj))^2

with c_ws the centre of sphere s of the arm's sphere model at q_w (``kinematics.SphereArm``) and d the
signed distance to each of the scene's boxes and cylinders. ``margin`` exceeds the 2 cm by which the
sphere model can under-cover the meshes (measured, and tested). The judge never reads this energy.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Sequence

import torch

from settling.energies.base import Energy
from settling.tasks.panda.kinematics import SphereArm, primitive_tensors, signed_distance
from settling.tasks.panda.problems import ARM


@dataclass
class PandaProblems:
    """B problems as tensors (sliceable, as the operator's batching needs): start, goal (B, 7) and the
    scenes' primitives padded to the largest scene."""

    ids: List[str]
    start: torch.Tensor
    goal: torch.Tensor
    position: torch.Tensor
    rotation: torch.Tensor
    half: torch.Tensor
    is_box: torch.Tensor
    real: torch.Tensor

    @staticmethod
    def of(problems: Sequence, dtype=torch.float64) -> "PandaProblems":
        pad = max(len(p.obstacles) for p in problems)
        prims = [primitive_tensors(p.obstacles, pad, dtype) for p in problems]
        stack = {k: torch.stack([t[k] for t in prims]) for k in prims[0]}
        return PandaProblems([p.id for p in problems], torch.tensor([p.start for p in problems], dtype=dtype),
                             torch.tensor([p.goal for p in problems], dtype=dtype), **stack)

    def __len__(self):
        return len(self.ids)

    def __getitem__(self, idx) -> "PandaProblems":
        if isinstance(idx, slice):
            ids = self.ids[idx]
        else:
            idx = torch.as_tensor(idx)
            ids = [self.ids[int(i)] for i in idx]
        return PandaProblems(ids, *(getattr(self, k)[idx] for k in
                                    ("start", "goal", "position", "rotation", "half", "is_box", "real")))

    def straight(self, waypoints: int) -> torch.Tensor:
        """(B, (W - 2) * 7): the free waypoints of the straight joint-space line from start to goal."""
        t = torch.linspace(0, 1, waypoints, dtype=self.start.dtype)[1:-1, None]
        return (self.start[:, None] + t * (self.goal - self.start)[:, None]).flatten(1)


def full_path(state: torch.Tensor, ctx: PandaProblems) -> torch.Tensor:
    """(B, W, 7): the start, the free waypoints of ``state`` and the goal."""
    free = state.reshape(state.shape[0], -1, ARM)
    return torch.cat((ctx.start[:, None], free, ctx.goal[:, None]), 1)


class PathEnergy(Energy):
    def __init__(self, arm: SphereArm, lower, upper, *, margin: float = 0.03, collision: float = 100.0,
                 smooth: float = 1.0, limits: float = 100.0):
        super().__init__()
        self.arm = arm
        self.register_buffer("lower", torch.as_tensor(lower, dtype=arm.dtype))
        self.register_buffer("upper", torch.as_tensor(upper, dtype=arm.dtype))
        self.margin, self.collision, self.smooth, self.limits = float(margin), float(collision), float(smooth), float(limits)

    def clearance(self, q: torch.Tensor, ctx: PandaProblems) -> torch.Tensor:
        """(B, W, S, P): each sphere's clearance from each primitive (padding: +inf)."""
        d = signed_distance(self.arm.centres(q), ctx.position, ctx.rotation, ctx.half, ctx.is_box)
        d = d - self.arm.radii[:, None]
        return torch.where(ctx.real[:, None, None], d, torch.full_like(d, float("inf")))

    def forward(self, state, ctx):
        q = full_path(state, ctx)
        W = q.shape[1]
        hit = (self.margin - self.clearance(q, ctx)).clamp(min=0).pow(2).sum((1, 2, 3))
        smooth = (W - 1) * torch.diff(q, dim=1).pow(2).sum((1, 2))
        over = ((q - self.upper).clamp(min=0) + (self.lower - q).clamp(min=0)).pow(2).sum((1, 2))
        return self.collision * hit + self.smooth * smooth + self.limits * over
