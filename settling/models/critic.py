"""Energy critics E_theta(s, c) -> (B,), trained with the margin loss on same-context pairs (paper section 6).

- ``MLPCritic``: an MLP with smooth activations on [s, features(c)];
- ``CompositionalCritic``: E(s, c) = sum_k phi(path in the frame of obstacle k) + psi(path), one shared
  obstacle potential summed over the obstacles plus a path-quality term, for any number of obstacles.

Both own their loss: the paper's hinge max(0, E(s+) - E(s-) + margin), plus terms the paper's loss does
not have: ``energy_reg`` mean(E+^2 + E-^2) (pins the arbitrary offset), ``grad_reg`` mean |grad_s E(s+)|^2
(flattens the valid basins, so that minima sit inside them), and ``dsm_weight`` x a denoising
score-matching term that shapes the basins around the positives: for s~ = s+ + eps, eps ~ N(0, sigma^2)
on the free coordinates and sigma drawn from ``dsm_sigmas``, mean |sigma grad E(s~) - eps / sigma|^2, so
that -grad E points back to the valid paths (Vincent 2011; as the composable potentials of
potential-based diffusion planning are trained). Their gradient comes from autograd (the ``Energy``
base class), so the operator needs nothing else.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from settling.energies.base import Energy, split_terms
from settling.errors import Unsupported, require
from settling.models.base import FlatEncoder, Model, check_sizes, features_of, mlp
from settling.states import make_state_space


def margin_loss(e_pos: torch.Tensor, e_neg: torch.Tensor, margin: float) -> torch.Tensor:
    """max(0, E(s+) - E(s-) + m), per pair."""
    return torch.relu(e_pos - e_neg + margin)


def ranking_accuracy(model, pairs) -> float:
    """Fraction of same-context (positive, negative) pairs ranked E(s+) < E(s-)."""
    with torch.no_grad():
        C, P, D = pairs.positives.shape
        Q = pairs.negatives.shape[1]
        f = pairs.features.float()
        ep = model.trained_energy(pairs.positives.float().reshape(C * P, D), f.repeat_interleave(P, 0)).reshape(C, P)
        en = model.trained_energy(pairs.negatives.float().reshape(C * Q, D), f.repeat_interleave(Q, 0)).reshape(C, Q)
        return float((ep[:, :, None] < en[:, None, :]).double().mean())


def window(clearance: torch.Tensor, reach: float) -> torch.Tensor:
    """The compact smooth window of a pair's potential: 1 at or inside the obstacle (clearance <= 0), 0 beyond
    ``reach``, (1 - u^2)^2 between (u = clearance / reach), C1 at both ends; an obstacle acts only near itself."""
    u = (clearance.clamp(min=0.0) / reach).clamp(max=1.0)
    return (1 - u * u) ** 2


def monotone_potential(x: torch.Tensor, heads: torch.Tensor) -> torch.Tensor:
    """(A,) sum_h softplus(a_h) softplus(softplus(k_h) (m_h - x)) for x (A,) and heads (A, 3H) = (a, k, m): positive
    and strictly decreasing in the clearance x, so that an obstacle repels every point near it and attracts none."""
    a, k, m = heads.chunk(3, dim=1)
    sp = nn.functional.softplus
    return (sp(a) * sp(sp(k) * (m - x[:, None]))).sum(1)


def joint_quality(q: torch.Tensor, tension_weight: torch.Tensor, rho: nn.Module, psi: nn.Module) -> torch.Tensor:
    """(B,) a learned quality of joint-space paths q (B, W, J): softplus(a) x the tension mean |n dq|^2, plus
    sum_w rho(n dq_w) / n over the segments, plus sum_w psi(q_w) / (n - 1) over the interior waypoints (what the
    joints' ranges cost), n = W - 1."""
    n = q.shape[1] - 1
    seg = torch.diff(q, dim=1) * n
    return (nn.functional.softplus(tension_weight) * seg.pow(2).sum(-1).mean(1) + rho(seg).squeeze(-1).sum(1) / n
            + psi(q[:, 1:-1]).squeeze(-1).sum(1) / (n - 1))


class MarginCritic(Energy, Model):
    """A critic trained with the regularised margin loss on critic pairs."""

    data = "critic_pairs"

    def _loss_settings(self, space, margin: float, energy_reg: float, grad_reg: float, dsm_weight: float,
                       dsm_sigmas) -> None:
        require(margin > 0, "margin", "> 0", margin)
        for key, v in (("energy_reg", energy_reg), ("grad_reg", grad_reg), ("dsm_weight", dsm_weight)):
            require(math.isfinite(v) and v >= 0, key, "finite and >= 0", v)
        require(len(dsm_sigmas) >= 1 and all(sg > 0 for sg in dsm_sigmas), "dsm_sigmas", "a non-empty list of values > 0",
                list(dsm_sigmas))
        self.margin, self.energy_reg, self.grad_reg = float(margin), float(energy_reg), float(grad_reg)
        self.dsm_weight, self.dsm_sigmas = float(dsm_weight), [float(sg) for sg in dsm_sigmas]
        self.register_buffer("free", space.interior().float(), persistent=False)

    def trained_energy(self, state, context) -> torch.Tensor:
        """The part of the energy the loss trains and the ranking reads: all of it, unless a critic adds a known
        term (one no parameter can change, so the loss, its energy regulariser above all, leaves it out)."""
        return self(state, context)

    def denoising_score(self, positives, feats, generator) -> torch.Tensor:
        """mean |sigma grad E(s+ + eps) - eps / sigma|^2 over the free coordinates, sigma cycling over
        ``dsm_sigmas`` across the batch."""
        B = positives.shape[0]
        sig = torch.tensor(self.dsm_sigmas)[torch.arange(B) % len(self.dsm_sigmas)][:, None]    # (B, 1)
        eps = torch.randn(positives.shape, generator=generator) * sig * self.free
        noisy = (positives.detach() + eps).requires_grad_(True)
        feats = self.denoising_features(feats, generator)
        (g,) = torch.autograd.grad(self.trained_energy(noisy, feats).sum(), noisy, create_graph=True)
        return ((sig * g - eps / sig) * self.free).pow(2).sum(1).mean()

    def denoising_features(self, feats, generator):
        """The context the denoising term is taken in: the positive's own (a critic may thin it)."""
        return feats

    def loss(self, batch, generator):
        """mean hinge + energy_reg * mean(E+^2 + E-^2) + grad_reg * mean |grad E(s+)|^2, and its logs."""
        sp, sn, feats = batch.positives, batch.negatives, batch.features
        if self.grad_reg > 0:
            sp = sp.requires_grad_(True)
        e_pos, e_neg = self.trained_energy(sp, feats), self.trained_energy(sn, feats)
        hinge = margin_loss(e_pos, e_neg, self.margin)
        total = hinge.mean()
        if self.energy_reg > 0:
            total = total + self.energy_reg * (e_pos.pow(2) + e_neg.pow(2)).mean()
        if self.grad_reg > 0:
            (g,) = torch.autograd.grad(e_pos.sum(), sp, create_graph=True)
            total = total + self.grad_reg * g.pow(2).sum(1).mean()
        dsm = None
        if self.dsm_weight > 0:
            dsm = self.denoising_score(batch.positives, feats, generator)
            total = total + self.dsm_weight * dsm
        with torch.no_grad():
            logs = {**batch.logs, "margin_violation_rate": float((hinge > 0).float().mean()),
                    "energy_gap": float((e_neg - e_pos).mean()),
                    "energy_pos": float(e_pos.mean()), "energy_neg": float(e_neg.mean()),
                    "energies/positives": e_pos.detach(), "energies/negatives": e_neg.detach()}
            if dsm is not None:
                logs["denoising_score"] = float(dsm)
        return total, logs

    def score(self, heldout) -> dict:
        return {"ranking_accuracy": ranking_accuracy(self, heldout)}

    def terms(self) -> dict:
        """{name: energy} of the parts its gradient can be compared by (the alignment by term)."""
        return {"total": self}


def require_smooth(activation: str) -> None:
    require(activation != "relu", "activation", "smooth (silu, softplus, tanh, gelu): the critic is descended",
            activation)


class MLPCritic(MarginCritic):
    """E_theta(s, c): an MLP with smooth activations on [s, features(c)] -> (B,) energy."""

    def __init__(self, space: dict, features: dict, hidden: int = 128, depth: int = 3, activation: str = "silu",
                 margin: float = 1.0, energy_reg: float = 0.01, grad_reg: float = 0.1, dsm_weight: float = 0.0,
                 dsm_sigmas=(0.05,)):
        super().__init__()
        require_smooth(activation)
        check_sizes(hidden=hidden, depth=depth)
        states = make_state_space(**space)
        self._loss_settings(states, margin, energy_reg, grad_reg, dsm_weight, dsm_sigmas)
        self.state_dim = states.dim
        self.encoder = FlatEncoder(features["dim"], features.get("token_dim"))
        self.net = mlp(self.state_dim + features["dim"], 1, hidden, depth, activation)

    def forward(self, state, context) -> torch.Tensor:
        dtype = next(self.net.parameters()).dtype
        feats = self.encoder(features_of(context).to(dtype))
        return self.net(torch.cat((state.to(dtype), feats), dim=-1)).squeeze(-1).to(state.dtype)


class CompositionalCritic(MarginCritic):
    """E(s, c) = sum_k sum_n w(d_nk) phi(waypoint n in the frame of obstacle k) + psi(path).

    - phi: one small MLP shared by every obstacle, of (dx / r, dy / r, (d - r) / scale, r / 0.1),
      where (dx, dy) is the waypoint relative to the obstacle's centre, d its distance and r the
      radius. w is a compact smooth window in the edge distance d - r: 1 inside the obstacle, 0
      beyond ``reach`` (C1 at both ends), so an obstacle only acts near itself and the energy of a
      context is the sum of its obstacles' potentials, for any K, in any order.
    - psi: a learned path-quality term: softplus(a) * tension (sum |w_{n+1} - w_n|^2 (N - 1)) plus
      sum_n rho(segment n (N - 1)), rho a small MLP of each segment's (dx, dy).
    Only (waypoint, obstacle) pairs that can fall inside the window are evaluated (on a spline state,
    the run of waypoints within max_radius + reach of the obstacle in x). Reads circular obstacles as
    tokens [x, y, r, mask] (``features.token_dim`` = 4); a radius above ``max_radius`` is refused.
    """

    def __init__(self, space: dict, features: dict, hidden: int = 32, depth: int = 2, activation: str = "silu",
                 reach: float = 0.1, scale: float = 0.05, quality_hidden: int = 32, max_radius: float = 0.15,
                 margin: float = 1.0, energy_reg: float = 0.01, grad_reg: float = 0.0, dsm_weight: float = 0.0,
                 dsm_sigmas=(0.05,), dsm_obstacles: str = "all"):
        super().__init__()
        require_smooth(activation)
        check_sizes(hidden=hidden, depth=depth, quality_hidden=quality_hidden)
        require(dsm_obstacles in ("all", "one"), "dsm_obstacles", "'all' (the denoising term on the sum over the "
                "context's obstacles) or 'one' (on one obstacle's potential, drawn per positive)", dsm_obstacles)
        self.dsm_obstacles = dsm_obstacles
        require(features.get("token_dim") == 4, "features.token_dim",
                "4 (circular obstacles [x, y, r, mask]) for a compositional critic", features.get("token_dim"))
        for key, v in (("reach", reach), ("scale", scale), ("max_radius", max_radius)):
            require(v > 0, key, "> 0", v)
        self.space = make_state_space(**space)
        self._loss_settings(self.space, margin, energy_reg, grad_reg, dsm_weight, dsm_sigmas)
        self.state_dim = self.space.dim
        self.reach, self.scale = float(reach), float(scale)
        self.phi = mlp(4, 1, hidden, depth, activation)
        self.max_radius = float(max_radius)
        if self.space.fixed_x:   # waypoints per obstacle window: the widest obstacle (r <= max_radius) plus reach, each side
            n = self.space.n_waypoints
            self.window = int(math.ceil(2 * (self.max_radius + self.reach) / (2.0 / (n - 1)))) + 2
        self.rho = mlp(2, 1, quality_hidden, 2, activation)
        self.tension_weight = nn.Parameter(torch.zeros(()))

    def denoising_features(self, feats, generator):
        """'one': each positive's context keeps one of its obstacles, drawn uniformly (a path valid among all of
        them is valid beside each one), so each obstacle's potential carries the denoising score near itself, as
        it must when potentials are summed at a K never trained on."""
        if self.dsm_obstacles == "all":
            return feats
        o = feats.reshape(feats.shape[0], -1, 4)
        real = o[..., 3] > 0
        u = torch.rand(real.shape, generator=generator, dtype=torch.float64).masked_fill(~real, -1.0)
        keep = torch.nn.functional.one_hot(u.argmax(1), real.shape[1]).bool() & real
        return torch.cat((o[..., :3], (o[..., 3:] * keep[..., None])), -1).flatten(1)

    def _pairs(self, wp: torch.Tensor, c: torch.Tensor, r: torch.Tensor, real: torch.Tensor):
        """(dx, dy, r, usable) of the (obstacle, waypoint) pairs that can fall inside the window.

        On a spline state the waypoints' x is fixed, so the waypoints within r + reach of an obstacle
        in x are known from the context alone: a fixed-size run of them per obstacle is gathered, and
        nothing else is computed (about 4x fewer pairs than all of them, and no data-dependent
        shapes). Otherwise every pair is used."""
        B, N, _ = wp.shape
        if self.space.fixed_x:
            if bool((real & (r > self.max_radius)).any()):
                raise Unsupported(f"the compositional critic was built for radii <= max_radius={self.max_radius}; "
                                  f"these contexts have radius {float(r[real].max()):.3f}")
            x = wp[0, :, 0]
            dx_grid = (x[-1] - x[0]) / (N - 1)
            first = torch.floor((c[..., 0] - r - self.reach - x[0]) / dx_grid).long()      # (B, K)
            idx = first[..., None] + torch.arange(self.window, device=wp.device)            # (B, K, W)
            inside = (idx >= 0) & (idx < N)
            idx = idx.clamp(0, N - 1)
            px = x[idx]
            py = torch.gather(wp[..., 1], 1, idx.flatten(1)).reshape(idx.shape)
            usable = inside & real[..., None]
            return px - c[..., 0:1], py - c[..., 1:2], r[..., None].expand_as(px), usable
        dx = wp[:, None, :, 0] - c[..., 0:1]                                                # (B, K, N)
        dy = wp[:, None, :, 1] - c[..., 1:2]
        return dx, dy, r[..., None].expand_as(dx), real[..., None].expand_as(dx)

    def pair_terms(self, wp: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        """(B, K, W) w * phi of every (obstacle, waypoint) pair that can fall inside the window (0 for the others),
        for waypoints (B, N, 2)."""
        B = wp.shape[0]
        if feats.shape[1] % 4:
            raise Unsupported(f"the compositional critic reads 4 features per obstacle; got {feats.shape[1]}")
        o = feats.reshape(B, -1, 4)
        c, r, real = o[..., :2], o[..., 2], o[..., 3] > 0
        rs = torch.where(real, r, torch.ones_like(r))                 # padding: any positive radius, masked below
        dx, dy, rr, usable = self._pairs(wp, c, rs, real)
        d = torch.sqrt(dx * dx + dy * dy + 1e-12)
        edge = d - rr
        x = torch.stack((dx / rr, dy / rr, edge / self.scale, rr / 0.1), -1)
        w = window(edge, self.reach) * usable.to(wp.dtype)             # 1 inside, 0 at reach (C1), 0 if unusable
        return w * self.phi(x).squeeze(-1)

    def obstacle_energy(self, wp: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        """(B,) sum over (waypoint, obstacle) pairs of w * phi, for waypoints (B, N, 2)."""
        return self.pair_terms(wp, feats).flatten(1).sum(1)

    def max_term(self, state, context) -> torch.Tensor:
        """(B,) the largest single pair potential w * phi of each state: 0 where no pair is positive and some pair
        lies outside the window, and the path's worst (obstacle, waypoint) interaction otherwise. A multi-start
        may rank its settled starts by it (``select: [max_term]``): a path is valid only if every pair is."""
        wp = self._waypoints(state)
        return self.pair_terms(wp, features_of(context).to(wp.dtype)).flatten(1).amax(1).to(state.dtype)

    def quality(self, wp: torch.Tensor) -> torch.Tensor:
        n = wp.shape[1] - 1
        seg = torch.diff(wp, dim=1) * n                                           # (B, N-1, 2)
        tension = seg.pow(2).sum(-1).mean(1)
        return nn.functional.softplus(self.tension_weight) * tension + self.rho(seg).squeeze(-1).sum(1) / n

    def _waypoints(self, state) -> torch.Tensor:
        """(B, N, 2) the waypoints of states, in the critic's dtype."""
        wp = self.space.decode(state.to(self.space.basis.dtype if hasattr(self.space, "basis") else state.dtype))
        return wp.to(self.tension_weight.dtype)

    def forward(self, state, context) -> torch.Tensor:
        wp = self._waypoints(state)
        return (self.obstacle_energy(wp, features_of(context).to(wp.dtype)) + self.quality(wp)).to(state.dtype)

    def part_energy(self, state, context, part: str) -> torch.Tensor:
        """The obstacle potentials ('constraint') or the path-quality term ('quality') alone."""
        wp = self._waypoints(state)
        e = self.obstacle_energy(wp, features_of(context).to(wp.dtype)) if part == "constraint" else self.quality(wp)
        return e.to(state.dtype)

    def terms(self) -> dict:
        return split_terms(self)
