"""Analytic consistency energies of the geometric task, each with its closed-form gradient.

Every energy is an ``nn.Module`` called as ``energy(state, context) -> (B,)``. An energy may also
implement ``energy_and_grad(state, context) -> ((B,), (B, D))``; the base class falls back to
autograd, so a learned critic only needs ``forward``. The operator uses whichever is available.

Waypoint energies are written on the (B, N, 2) path and reach the state through the state
space's linear ``decode`` / ``pullback`` pair (see ``settling.states``).
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from settling.envs.geometric import ENERGY_RADIUS
from settling.states import StateSpace


class Energy(nn.Module):
    """Base class: ``forward`` gives (B,) energies; ``energy_and_grad`` adds (B, D) gradients."""

    def energy_and_grad(self, state: torch.Tensor, context) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.enable_grad():
            s = state.detach().requires_grad_(True)
            energy = self(s, context)
            (grad,) = torch.autograd.grad(energy.sum(), s)
        return energy.detach(), grad


class WaypointEnergy(Energy):
    """An energy of the decoded path. Subclasses implement ``path_energy_and_grad``."""

    def __init__(self, space: StateSpace, weight: float):
        super().__init__()
        self.space = space
        self.weight = float(weight)

    def path_energy_and_grad(self, waypoints, context):  # -> (B,), (B, N, 2)
        raise NotImplementedError

    def path_energy(self, waypoints, context):
        return self.path_energy_and_grad(waypoints, context)[0]

    def forward(self, state, context):
        return self.path_energy(self.space.decode(state), context)

    def energy_and_grad(self, state, context):
        energy, grad_wp = self.path_energy_and_grad(self.space.decode(state), context)
        return energy, self.space.pullback(grad_wp)


class ObstacleBarrier(WaypointEnergy):
    """weight * sum over waypoints and obstacles of relu(radius - d)^2, d = sqrt(|p - c|^2 + eps)."""

    def __init__(self, space: StateSpace, weight: float = 80.0, radius: float = ENERGY_RADIUS, eps: float = 1e-8):
        super().__init__(space, weight)
        self.radius, self.eps = float(radius), float(eps)

    def path_energy(self, waypoints, context):
        # Written with differentiable ops so that autograd through ``forward`` is a real check.
        diff = waypoints[:, :, None, :] - context.centres[:, None, :, :]      # (B, N, K, 2)
        d = torch.sqrt(diff.pow(2).sum(-1) + self.eps)                       # (B, N, K)
        return self.weight * torch.relu(self.radius - d).pow(2).flatten(1).sum(1)

    def path_energy_and_grad(self, waypoints, context):
        diff = waypoints[:, :, None, :] - context.centres[:, None, :, :]      # (B, N, K, 2)
        d = torch.sqrt(diff.pow(2).sum(-1) + self.eps)                       # (B, N, K)
        pen = torch.relu(self.radius - d)                                     # (B, N, K)
        energy = self.weight * pen.pow(2).flatten(1).sum(1)                   # (B,)
        coef = (-2.0 * self.weight) * pen / d                                 # dE/dd * dd/d(diff) scale
        grad = (coef[..., None] * diff).sum(2)                                # (B, N, 2)
        return energy, grad


class Endpoint(WaypointEnergy):
    """weight * (|s[0] - start|^2 + |s[-1] - goal|^2)."""

    def path_energy_and_grad(self, waypoints, context):
        start = waypoints.new_tensor(context.start)
        goal = waypoints.new_tensor(context.goal)
        e0, e1 = waypoints[:, 0] - start, waypoints[:, -1] - goal            # (B, 2)
        energy = self.weight * (e0.pow(2).sum(1) + e1.pow(2).sum(1))
        grad = torch.zeros_like(waypoints)
        grad[:, 0], grad[:, -1] = 2.0 * self.weight * e0, 2.0 * self.weight * e1
        return energy, grad

    def path_energy(self, waypoints, context):
        start, goal = waypoints.new_tensor(context.start), waypoints.new_tensor(context.goal)
        return self.weight * ((waypoints[:, 0] - start).pow(2).sum(1) + (waypoints[:, -1] - goal).pow(2).sum(1))


def second_differences(waypoints: torch.Tensor) -> torch.Tensor:
    """(B, N-2, 2): d2[j] = s[j+2] - 2 s[j+1] + s[j]."""
    return waypoints[:, 2:] - 2.0 * waypoints[:, 1:-1] + waypoints[:, :-2]


class Smoothness(WaypointEnergy):
    """weight * sum |d2|^2, with its exact gradient 2 w (d2[i-2] - 2 d2[i-1] + d2[i])."""

    def path_energy(self, waypoints, context):
        return self.weight * second_differences(waypoints).pow(2).flatten(1).sum(1)

    def path_energy_and_grad(self, waypoints, context):
        d2 = second_differences(waypoints)                                    # (B, N-2, 2)
        energy = self.weight * d2.pow(2).flatten(1).sum(1)
        grad = torch.zeros_like(waypoints)
        grad[:, 2:] += d2
        grad[:, 1:-1] -= 2.0 * d2
        grad[:, :-2] += d2
        return energy, 2.0 * self.weight * grad


class ReleasedSmoothness(Smoothness):
    """The released direct-descent smoothness term, kept for fidelity: NOT a gradient.

    Its energy is the same ``weight * sum |d2|^2``, but the update it returns is the released
    stencil, shifted by one waypoint: r[0] = r[N-1] = 0 and, for i = 1..N-2,
    r[i] = d2[i-1] - 2 d2[i-2] + d2[i-3], with d2 indices outside 0..N-4 read as zero (so the last
    second difference is never read). The update is 2 w r. See evidence-I.md.
    """

    def path_energy_and_grad(self, waypoints, context):
        energy = self.path_energy(waypoints, context)
        d2 = second_differences(waypoints)[:, :-1]                            # (B, N-3, 2): d2[0..N-4]
        r = torch.zeros_like(waypoints)
        n = waypoints.shape[1]
        # i = 1..N-2 reads d2[i-1] (valid for i <= N-3), d2[i-2] (i >= 2), d2[i-3] (i >= 3).
        r[:, 1:n - 2] += d2
        r[:, 2:n - 1] -= 2.0 * d2[:, : n - 3]
        r[:, 3:n - 1] += d2[:, : n - 4]
        return energy, 2.0 * self.weight * r


class ProposalAnchor(Energy):
    """weight * |s - a|^2, with a = ``context.anchor`` (the proposal, or the tie-broken init)."""

    def __init__(self, weight: float = 0.05):
        super().__init__()
        self.weight = float(weight)

    def forward(self, state, context):
        return self.weight * (state - context.anchor).pow(2).sum(1)

    def energy_and_grad(self, state, context):
        diff = state - context.anchor
        return self.weight * diff.pow(2).sum(1), 2.0 * self.weight * diff


class EnergySum(Energy):
    """A weighted sum of energies; the gradient is the same weighted sum of theirs."""

    def __init__(self, terms: Sequence[nn.Module], weights: Sequence[float] | None = None):
        super().__init__()
        self.terms = nn.ModuleList(terms)
        self.weights = [1.0] * len(self.terms) if weights is None else [float(w) for w in weights]
        if len(self.weights) != len(self.terms):
            raise ValueError(f"EnergySum got {len(self.terms)} terms but {len(self.weights)} weights")

    def forward(self, state, context):
        return sum(w * term(state, context) for w, term in zip(self.weights, self.terms))

    def energy_and_grad(self, state, context):
        total_e, total_g = None, None
        for w, term in zip(self.weights, self.terms):
            e, g = energy_and_grad(term, state, context)
            e, g = (e, g) if w == 1.0 else (w * e, w * g)
            total_e = e if total_e is None else total_e + e
            total_g = g if total_g is None else total_g + g
        return total_e, total_g


def energy_and_grad(energy, state, context, mode: str = "auto"):
    """(B,) energies and (B, D) gradients of any energy callable.

    ``mode='auto'`` uses the energy's own ``energy_and_grad`` when it has one (analytic), else
    autograd; ``mode='autograd'`` always differentiates ``forward``.
    """
    if mode == "auto" and hasattr(energy, "energy_and_grad"):
        return energy.energy_and_grad(state, context)
    if mode not in ("auto", "autograd"):
        raise ValueError(f"gradient mode must be 'auto' or 'autograd', got {mode!r}")
    return Energy.energy_and_grad(energy, state, context)
