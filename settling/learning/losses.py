"""Every training loss, task-free.

- ``squared_loss``: the proposal's (the conditional mean is its minimiser: Theorem 1);
- ``margin_loss`` and ``regularised_margin_loss``: the critic's hinge max(0, E(s+) - E(s-) + m),
  plus the two regularisers this project adds (see README, "Where we differ");
- ``info_nce``: IBC's, over uniform and Langevin-refined negatives;
- the MDN's negative log-likelihood and the DDPM's epsilon-MSE are methods of those models
  (``MDNProposal.nll``, ``DDPM.loss``), since they need the models' parameterisation.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class CriticLossConfig:
    """The critic's loss and its hard-negative mining (the paper task's; slalom's has the same keys)."""

    margin: float = 1.0
    energy_reg: float = 0.01     # + energy_reg * mean(E+^2 + E-^2): pins the arbitrary offset
    grad_reg: float = 0.1        # + grad_reg * mean |grad_s E(s+)|^2: flattens the valid basins, so minima sit inside them
    hard_negatives: bool = False  # mine negatives by settling the current critic (IBC-style)
    hard_every: int = 250
    hard_contexts: int = 256
    hard_fraction: float = 0.5   # share of negatives drawn from the mined pool once it exists


def squared_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """mean over the batch of |pred - target|^2 (summed over coordinates)."""
    return (pred - target).pow(2).sum(1).mean()


def margin_loss(e_pos: torch.Tensor, e_neg: torch.Tensor, margin: float) -> torch.Tensor:
    """max(0, E(s+) - E(s-) + m), per pair."""
    return torch.relu(e_pos - e_neg + margin)


def regularised_margin_loss(model, sp, sn, feats, lc):
    """The critic's loss: mean margin hinge + energy_reg * mean(E+^2 + E-^2) + grad_reg * mean |grad E(s+)|^2.
    Returns (loss, per-pair hinge, E(s+), E(s-))."""
    if lc.grad_reg > 0:
        sp = sp.requires_grad_(True)
    e_pos, e_neg = model(sp, feats), model(sn, feats)
    hinge = margin_loss(e_pos, e_neg, lc.margin)
    loss = hinge.mean()
    if lc.energy_reg > 0:
        loss = loss + lc.energy_reg * (e_pos.pow(2) + e_neg.pow(2)).mean()
    if lc.grad_reg > 0:
        (g,) = torch.autograd.grad(e_pos.sum(), sp, create_graph=True)
        loss = loss + lc.grad_reg * g.pow(2).sum(1).mean()
    return loss, hinge, e_pos, e_neg


def ranking_accuracy(model, split: dict) -> float:
    """Fraction of same-context (positive, negative) pairs ranked E(s+) < E(s-)."""
    with torch.no_grad():
        C, P, D = split["positives"].shape
        Q = split["negatives"].shape[1]
        f = split["features"].float()
        ep = model(split["positives"].float().reshape(C * P, D), f.repeat_interleave(P, 0)).reshape(C, P)
        en = model(split["negatives"].float().reshape(C * Q, D), f.repeat_interleave(Q, 0)).reshape(C, Q)
        return float((ep[:, :, None] < en[:, None, :]).double().mean())


def info_nce(model, feats, zp, gen, *, negatives: int, langevin_fraction: float, langevin_steps: int,
             langevin_step_size: float, langevin_noise: float, near_fraction: float = 0.0, near_sigma: float = 0.1):
    """IBC's InfoNCE: the positive ``zp`` (B, F) against ``negatives`` draws per positive: uniform in
    the training box, a ``langevin_fraction`` of them refined by Langevin on the current energy, and
    a ``near_fraction`` replaced by the positive plus N(0, near_sigma^2) noise (standardised units),
    so the energy must also be sharp near the data, where uniform negatives never land.
    ``feats`` are the raw context features; the model encodes them. Returns (loss, logits)."""
    B = zp.shape[0]
    h = model.encode(feats)
    neg = model.uniform((B, negatives), gen)
    n_ref = int(round(langevin_fraction * negatives))
    n_near = min(negatives - n_ref, int(round(near_fraction * negatives)))
    if n_ref:
        model.eval()
        neg[:, :n_ref] = model.langevin(neg[:, :n_ref], h.detach(), steps=langevin_steps,
                                        step_size=langevin_step_size, noise=langevin_noise, generator=gen)
        model.train()
    if n_near:
        neg[:, negatives - n_near:] = zp[:, None] + near_sigma * torch.randn(B, n_near, zp.shape[1], generator=gen)
    cand = torch.cat((zp[:, None], neg), dim=1)                                    # (B, 1 + negatives, F), positive first
    logits = -model.energy(cand, h)
    return torch.nn.functional.cross_entropy(logits, torch.zeros(B, dtype=torch.long)), logits
