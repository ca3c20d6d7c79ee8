"""The planar arm's learned energy: a critic compositional over the discs, trained with the margin loss.

    E(s, c) = sum_{u, link l, disc k} win(d_ulk) phi(d_ulk / scale; r_k / 0.1, link l) / n
            + softplus(a) tension(q) + sum_w rho(q_{w+1} - q_w) / (W - 1) + sum_w psi(q_w) / (W - 2)
            + limits * sum_{w, j} max(0, |q_wj| - limit_j)^2

with u over the path's configurations at n = ``substeps`` per segment, d_ulk the clearance of link l at u from disc
k (the task's own geometry, ``core.link_clearances``), ``win`` the compact window of ``settling.models.critic`` and
phi one monotone pair potential shared by every (link, disc) pair: positive and decreasing in the clearance, its
heads read from the disc's radius and the link. What it learns of one disc it applies to any number of them. rho
and psi learn the path's quality; the limit term is known. It reads a context through its features alone.
"""
from __future__ import annotations

import torch
from torch import nn

from settling.energies.base import split_terms
from settling.errors import require
from settling.models.base import check_sizes, features_of, mlp
from settling.models.critic import MarginCritic, joint_quality, monotone_potential, require_smooth, window
from settling.states import make_state_space
from settling.tasks.arm.core import JOINTS, densify, discs_from_features, link_clearances
from settling.tasks.joints import joint_path


class DiscCritic(MarginCritic):
    def __init__(self, space: dict, features: dict, hidden: int = 32, depth: int = 2, activation: str = "silu",
                 reach: float = 0.1, scale: float = 0.03, quality_hidden: int = 32, heads: int = 4, substeps: int = 4,
                 limits: float = 1000.0, margin: float = 1.0, energy_reg: float = 0.001, grad_reg: float = 0.0,
                 dsm_weight: float = 0.0, dsm_sigmas=(0.05,)):
        super().__init__()
        require_smooth(activation)
        check_sizes(hidden=hidden, depth=depth, quality_hidden=quality_hidden, heads=heads, substeps=substeps)
        for key in ("links", "limits"):
            require(len(features.get(key) or []) == JOINTS, f"features.{key}", "3 numbers (a planar arm task)",
                    features.get(key))
        for key, v in (("reach", reach), ("scale", scale)):
            require(v > 0, key, "> 0", v)
        require(limits >= 0, "limits", ">= 0", limits)
        self.space = make_state_space(**space)
        self._loss_settings(self.space, margin, energy_reg, grad_reg, dsm_weight, dsm_sigmas)
        self.state_dim = self.space.dim
        self.waypoints = self.state_dim // JOINTS + 2
        self.links = [float(v) for v in features["links"]]
        self.register_buffer("bound", torch.tensor([float(v) for v in features["limits"]]), persistent=False)
        self.reach, self.scale, self.substeps, self.limits = float(reach), float(scale), int(substeps), float(limits)
        self.phi = mlp(1 + JOINTS, 3 * heads, hidden, depth, activation)       # (r / 0.1, link one-hot) -> heads
        self.rho = mlp(JOINTS, 1, quality_hidden, 2, activation)
        self.psi = mlp(JOINTS, 1, quality_hidden, 2, activation)
        self.tension_weight = nn.Parameter(torch.zeros(()))

    def _path(self, state, context):
        feats = features_of(context).to(self.tension_weight.dtype)
        return joint_path(state.to(feats.dtype), feats[:, :JOINTS], feats[:, JOINTS:2 * JOINTS], self.waypoints), feats

    def obstacle_energy(self, q: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        centres, radii, mask = discs_from_features(feats)
        used = mask.any(0)
        centres, radii, mask = centres[:, used], radii[:, used], mask[:, used]
        clear = link_clearances(densify(q, self.substeps), self.links, centres, radii, mask)     # (B, M, 3, K)
        clear = torch.where(mask[:, None, None], clear, torch.full_like(clear, 10.0))        # padding: out of reach
        B, K = radii.shape
        kind = torch.cat((radii[:, None, :, None].expand(B, JOINTS, K, 1) / 0.1,
                          torch.eye(JOINTS, dtype=q.dtype)[None, :, None, :].expand(B, JOINTS, K, JOINTS)), -1)
        heads = self.phi(kind.reshape(-1, 1 + JOINTS)).reshape(B, 1, JOINTS, K, -1)             # per (link, disc)
        x = clear / self.scale
        phi = monotone_potential(x.reshape(-1), heads.expand(*clear.shape, heads.shape[-1]).reshape(x.numel(), -1))
        e = window(clear, self.reach) * phi.reshape(clear.shape) * mask[:, None, None]
        return e.flatten(1).sum(1) / self.substeps

    def known(self, q: torch.Tensor) -> torch.Tensor:
        return self.limits * (q.abs() - self.bound.to(q)).clamp(min=0).pow(2).sum((1, 2))

    def trained_energy(self, state, context) -> torch.Tensor:
        """The learned terms alone (the known limit term has no parameter)."""
        q, feats = self._path(state, context)
        return (self.obstacle_energy(q, feats) + joint_quality(q, self.tension_weight, self.rho, self.psi)
                ).to(state.dtype)

    def forward(self, state, context) -> torch.Tensor:
        q, feats = self._path(state, context)
        return (self.obstacle_energy(q, feats) + joint_quality(q, self.tension_weight, self.rho, self.psi)
                + self.known(q)).to(state.dtype)

    def part_energy(self, state, context, part: str) -> torch.Tensor:
        q, feats = self._path(state, context)
        e = (self.obstacle_energy(q, feats) if part == "constraint"
             else joint_quality(q, self.tension_weight, self.rho, self.psi) + self.known(q))
        return e.to(state.dtype)

    def terms(self) -> dict:
        return split_terms(self)
