"""The Panda's learned energy: a critic compositional over the scene's primitives, trained with the margin loss.

    E(s, c) = sum_{waypoint w, sphere k, primitive p} win(d_wkp) phi(d_wkp / scale, r_k / 0.1, box_p, link_k)
            + softplus(a) tension(q) + sum_w rho(q_{w+1} - q_w) / (W - 1) + sum_w psi(q_w) / (W - 2)
            + limits * sum_{w, j} excess_wj^2

with w running over the path's interior configurations at ``substeps`` per segment (``ends`` in the first and the
last; each configuration weighted by 1 / its segment's count, ``energy.densify``), d_wkp the clearance of sphere k of the arm's sphere model at w from primitive p (its signed
distance less its radius, from the differentiable geometry of ``kinematics``), ``win`` a compact window (1 inside
the primitive, 0 beyond ``reach``, C1 at both ends) and phi one small network shared by every (sphere, primitive)
pair: what it has learned of one primitive it applies to any scene, with any number of primitives, in any order.
With ``pair: free`` phi is an MLP of all four; with ``pair: monotone`` it is ``monotone_potential``: a positive sum
of ``heads`` softplus ramps in the clearance whose weights, slopes and offsets an MLP reads from (r_k, box_p,
link_k), so that phi, and with the window the pair's whole term, is positive and decreasing in the clearance: an
obstacle can only push a sphere out, and no equilibrium of the obstacle term sits inside one. With ``goal_input``
the pair's kind also holds g_kp, the goal's own clearance of the pair (sphere k at the goal against primitive p;
a constant of the context): a grasp puts the fingers next to their target at the goal, and a potential blind to
that must either push the way in away or let the fingers clip the target on it.
rho and psi learn the path's quality and the joints' ranges from the pairs. The last term is known, not learned:
the squared excess of each waypoint's joints beyond the robot URDF's limits (``judge.joint_limits``), weighted by
``limits`` (0: off), as the sphere model's geometry is known. The geometry is known; what an
obstacle costs, and where the valid paths are, is learned. Reads the contexts through their features alone
(``energy.PandaContext.features``), as every model does.
"""
from __future__ import annotations

import torch
from torch import nn

from settling.energies.base import split_terms
from settling.models.base import check_sizes, features_of, mlp
from settling.models.critic import MarginCritic, joint_quality, monotone_potential, require_smooth, window
from settling.errors import require
from settling.states import make_state_space
from settling.tasks.joints import joint_path
from settling.tasks.panda.energy import goal_clearance, path_pairs, primitives_from_features
from settling.tasks.panda.judge import joint_limits
from settling.tasks.panda.kinematics import SphereArm
from settling.tasks.panda.problems import ARM


PAIRS = ("free", "monotone")


class PrimitiveCritic(MarginCritic):
    def __init__(self, space: dict, features: dict, hidden: int = 32, depth: int = 2, activation: str = "silu",
                 reach: float = 0.08, scale: float = 0.03, quality_hidden: int = 32, margin: float = 1.0,
                 energy_reg: float = 0.01, grad_reg: float = 0.0, dsm_weight: float = 0.0, dsm_sigmas=(0.05,),
                 substeps: int = 1, limits: float = 0.0, pair: str = "free", heads: int = 4, goal_input: bool = False,
                 ends: int = 0):
        super().__init__()
        require_smooth(activation)
        check_sizes(hidden=hidden, depth=depth, quality_hidden=quality_hidden)
        require(features.get("robot") is not None, "features.robot", "the sphere model's URDF (a Panda task)",
                features.get("robot"))
        for key, v in (("reach", reach), ("scale", scale)):
            require(v > 0, key, "> 0", v)
        require(int(substeps) >= 1, "substeps", ">= 1", substeps)
        require(int(ends) >= 0, "ends", ">= 0 (0: the ends at substeps too)", ends)
        require(limits >= 0, "limits", ">= 0", limits)
        require(pair in PAIRS, "pair", f"one of {list(PAIRS)}", pair)
        check_sizes(heads=heads)
        self.pair = pair
        self.goal_input = bool(goal_input)
        self.substeps, self.ends, self.limits = int(substeps), int(ends), float(limits)
        lower, upper = joint_limits()
        self.register_buffer("lower", torch.as_tensor(lower, dtype=torch.float32), persistent=False)
        self.register_buffer("upper", torch.as_tensor(upper, dtype=torch.float32), persistent=False)
        self.space = make_state_space(**space)
        self._loss_settings(self.space, margin, energy_reg, grad_reg, dsm_weight, dsm_sigmas)
        self.state_dim = self.space.dim
        self.waypoints = self.state_dim // ARM + 2
        self.reach, self.scale = float(reach), float(scale)
        self.arm = SphereArm(features["robot"], torch.float32, fingers=features.get("fingers"))
        self.n_links = len(self.arm.link_names)
        kind = 2 + self.n_links + int(self.goal_input)      # radius, is_box, link (and the goal's clearance of the pair)
        if pair == "free":
            self.phi = mlp(1 + kind, 1, hidden, depth, activation)
        else:                                     # the heads' (weight, slope, offset), from the pair's kind alone
            self.phi = mlp(kind, 3 * heads, hidden, depth, activation)
        self.rho = mlp(ARM, 1, quality_hidden, 2, activation)
        self.psi = mlp(ARM, 1, quality_hidden, 2, activation)
        self.tension_weight = nn.Parameter(torch.zeros(()))

    def path(self, state: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        return joint_path(state.to(feats.dtype), feats[:, :ARM], feats[:, ARM:2 * ARM], self.waypoints)

    def obstacle_energy(self, q: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        """(B,) the sum of every (configuration, sphere, primitive) term of paths q (B, W', 7)."""
        row, e = self.pair_terms(q, feats)
        return torch.zeros(q.shape[0], dtype=q.dtype).index_add(0, row, e)

    def max_term(self, state, context) -> torch.Tensor:
        """(B,) the largest single term of the obstacle sum (one sphere at one configuration against one
        primitive): 0 where no pair is within ``reach``. A path is valid only if every pair is clear, so a
        multi-start may rank its candidates by their worst pair (``select: [max_term]``) rather than by the sum."""
        q, feats = self._path(state, context)
        row, e = self.pair_terms(q, feats)
        return torch.zeros(q.shape[0], dtype=q.dtype).scatter_reduce(0, row, e, "amax").to(state.dtype)

    def pair_terms(self, q: torch.Tensor, feats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The obstacle sum's terms of paths q (B, W', 7): (A,) the path each term belongs to, and (A,) the term,
        win(d) phi(d, kind) times its configuration's weight, for every (configuration, sphere, primitive) pair
        within ``reach``."""
        prims = primitives_from_features(feats)
        row, sphere, prim, clear, weight = path_pairs(q, self.arm, prims, self.reach, self.substeps, self.ends)
        win = window(clear, self.reach)
        # A pair's kind is a constant of its context, and one pair recurs at many of the path's configurations:
        # the kind (and with the monotone potential its heads) is computed once per distinct (row, sphere,
        # primitive), then gathered.
        S, P = len(self.arm.radii), prims["is_box"].shape[1]
        distinct, at = torch.unique((row * S + sphere) * P + prim, return_inverse=True)
        r, k, p = distinct // (S * P), distinct // P % S, distinct % P
        link = nn.functional.one_hot(self.arm.index[k], self.n_links).to(q.dtype)
        kind = [(self.arm.radii[k] / 0.1)[:, None], prims["is_box"][r, p].to(q.dtype)[:, None], link]
        if self.goal_input:
            kind.append((self.goal_clearance(q, prims, r, k, p) / self.scale)[:, None])
        kind = torch.cat(kind, 1)
        x = clear / self.scale
        if self.pair == "free":
            phi = self.phi(torch.cat((x[:, None], kind.index_select(0, at)), 1)).squeeze(-1)
        else:
            phi = monotone_potential(x, self.phi(kind).index_select(0, at))
        return row, win * phi * weight.to(phi)

    def goal_clearance(self, q: torch.Tensor, prims: dict, row, sphere, prim) -> torch.Tensor:
        """(A,) the goal's own clearance of each pair (sphere k at the goal q[:, -1], primitive p), within
        [-reach, reach]: a grasp's fingers sit near its target at the goal, and with it the potential can tell the
        way in to a grasp from a collision. A constant of the context: no gradient."""
        with torch.no_grad():
            d = goal_clearance(q, self.arm, prims, row, sphere, prim)
        return d.to(q.dtype).clamp(min=-self.reach, max=self.reach)

    def quality(self, q: torch.Tensor) -> torch.Tensor:
        return joint_quality(q, self.tension_weight, self.rho, self.psi)

    def known(self, q: torch.Tensor) -> torch.Tensor:
        """(B,) the known term: ``limits`` times the squared excess beyond the URDF's joint limits (0 when off)."""
        lo, hi = self.lower.to(q), self.upper.to(q)
        return self.limits * ((q - hi).clamp(min=0) + (lo - q).clamp(min=0)).pow(2).sum((1, 2))

    def _path(self, state, context):
        feats = features_of(context).to(self.tension_weight.dtype)
        return self.path(state, feats), feats

    def trained_energy(self, state, context) -> torch.Tensor:
        """The learned terms alone: the known one has no parameter, and the energy regulariser would otherwise
        push the learned terms to cancel it on the negatives that leave the limits."""
        q, feats = self._path(state, context)
        return (self.obstacle_energy(q, feats) + self.quality(q)).to(state.dtype)

    def forward(self, state, context) -> torch.Tensor:
        q, feats = self._path(state, context)
        return (self.obstacle_energy(q, feats) + self.quality(q) + self.known(q)).to(state.dtype)

    def part_energy(self, state, context, part: str) -> torch.Tensor:
        q, feats = self._path(state, context)
        e = self.obstacle_energy(q, feats) if part == "constraint" else self.quality(q) + self.known(q)
        return e.to(state.dtype)

    def terms(self) -> dict:
        """The primitives' potentials ('constraint'), the path terms and the known limit term ('quality'), the total."""
        return split_terms(self)
