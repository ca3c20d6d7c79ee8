"""What every energy shares, and nothing task-specific.

An energy is any callable ``energy(state (B, D), context) -> (B,)``. ``Energy`` adds
``energy_and_grad`` through autograd, so a learned critic only needs ``forward``; analytic
energies override it with their closed form. ``EnergySum`` adds energies, and ``ProposalAnchor``
is the paper's anchor term lam |s - a|^2 around ``context.anchor``.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn


class Energy(nn.Module):
    """Base class: ``forward`` gives (B,) energies; ``energy_and_grad`` adds (B, D) gradients."""

    def energy_and_grad(self, state: torch.Tensor, context) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.enable_grad():
            s = state.detach().requires_grad_(True)
            energy = self(s, context)
            (grad,) = torch.autograd.grad(energy.sum(), s)
        return energy.detach(), grad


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


class Part(Energy):
    """One named part of an energy that has ``part_energy(state, context, part)`` (a critic's constraint or quality
    term, an analytic energy's), as an energy of its own."""

    def __init__(self, energy, part: str):
        super().__init__()
        self.whole, self.part = energy, part

    def forward(self, state, context):
        return self.whole.part_energy(state, context, self.part)


def split_terms(energy) -> dict:
    """{'constraint', 'quality', 'total'} of an energy with ``part_energy``: what the alignment by term compares."""
    return {"constraint": Part(energy, "constraint"), "quality": Part(energy, "quality"), "total": energy}


class EnergySum(Energy):
    """A weighted sum of energies; the gradient is the same weighted sum of theirs."""

    def __init__(self, terms: Sequence[nn.Module], weights: Sequence[float] | None = None):
        super().__init__()
        self.terms = nn.ModuleList(terms)
        self.weights = [1.0] * len(self.terms) if weights is None else [float(w) for w in weights]
        if len(self.weights) != len(self.terms):
            raise ValueError(f"EnergySum got {len(self.terms)} terms but {len(self.weights)} weights")
        if any(hasattr(t, "max_term") for t in self.terms):
            self.max_term = self._max_term          # only a sum that has a term of terms offers one

    def _max_term(self, state, context):
        """(B,) the largest single term of the terms that are sums of terms (weighted), such as a barrier's
        (waypoint, obstacle) terms; the other terms (a path's tension) are not a constraint's and are left out."""
        return torch.stack([w * t.max_term(state, context) for w, t in zip(self.weights, self.terms)
                            if hasattr(t, "max_term")]).amax(0)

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
