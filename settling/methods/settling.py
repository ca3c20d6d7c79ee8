"""Settling as a method of the harness: proposal -> one-time tie-break -> settle on an energy.

A method is any callable ``method(context) -> (waypoints (B, N, 2), info)`` where ``info`` holds
at least ``diverged`` (B,). The baselines in ``settling.baselines`` have the same shape, so the
harness runs every method the same way, through the same validity rule.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import torch

from settling.energies.analytic import EnergySum, ObstacleBarrier, ProposalAnchor, Smoothness
from settling.operator import check_settle_args, settle
from settling.proposals import seeded_tie_break
from settling.states import StateSpace


@dataclass
class OperatorConfig:
    """The settling operator's knobs, with the released protocol's values as defaults."""

    state: str = "spline"          # 'spline' (7 control-point heights) or 'waypoints' (40 x 2)
    steps: int = 120
    lr: float = 0.025
    sigma: float = 0.30            # one-time tie-break std on the interior coordinates
    clip: Optional[float] = 2.0    # per-sample global-norm gradient clip (None: off)
    lam_obs: float = 80.0
    lam_anchor: float = 0.05
    lam_smooth: float = 0.0
    anchor_to: str = "init"        # 'init': anchor to the tie-broken state (released); 'proposal': to pi(c)
    grad: str = "auto"             # 'auto' (analytic when available) or 'autograd'
    tol: float = 1e-3              # convergence: final gradient norm below tol
    tie_break_offset: int = 30000  # the tie-break stream for context seed i is default_rng(i + offset)


def operator_config(cfg) -> OperatorConfig:
    """The typed OperatorConfig of an eval config (``cfg.operator``)."""
    from omegaconf import OmegaConf
    return OperatorConfig(**OmegaConf.to_container(cfg.operator, resolve=True))


def validate_operator_config(cfg) -> None:
    check_settle_args(cfg.steps, cfg.lr, cfg.clip, cfg.tol)
    if cfg.sigma < 0:
        raise ValueError(f"operator.sigma must be >= 0, got {cfg.sigma}")
    if cfg.anchor_to not in ("init", "proposal"):
        raise ValueError(f"operator.anchor_to must be 'init' or 'proposal', got {cfg.anchor_to!r}")
    if cfg.grad not in ("auto", "autograd"):
        raise ValueError(f"operator.grad must be 'auto' or 'autograd', got {cfg.grad!r}")
    for key in ("lam_obs", "lam_anchor", "lam_smooth"):
        if getattr(cfg, key) < 0:
            raise ValueError(f"operator.{key} must be >= 0, got {getattr(cfg, key)}")


def analytic_constraint(space: StateSpace, cfg) -> torch.nn.Module:
    """E_constraint of the geometric task: the obstacle barrier (plus smoothness if weighted)."""
    terms = [ObstacleBarrier(space, cfg.lam_obs)]
    if cfg.lam_smooth > 0:
        terms.append(Smoothness(space, cfg.lam_smooth))
    return EnergySum(terms)


class Settling:
    """proposal(c) + tie-break, then ``settle`` on E = constraint + anchor (the paper's E_total).

    ``constraint=None`` leaves only the anchor, whose minimum is the initial state: the proposal
    passes through unchanged (the 'energy = none' row of the learned grid).
    """

    def __init__(self, space: StateSpace, proposal: Callable, constraint: Optional[Callable], cfg,
                 *, record: bool = False, step_hook: Optional[Callable] = None):
        validate_operator_config(cfg)
        self.space, self.proposal, self.cfg = space, proposal, cfg
        self.record, self.step_hook = record, step_hook
        terms = [] if constraint is None else [constraint]
        if cfg.lam_anchor > 0:
            terms.append(ProposalAnchor(cfg.lam_anchor))
        self.energy = EnergySum(terms) if terms else None

    def tie_break(self, context, interior: torch.Tensor) -> torch.Tensor:
        return seeded_tie_break(context.seeds.tolist(), self.cfg.sigma, interior,
                                offset=self.cfg.tie_break_offset, dtype=context.centres.dtype,
                                device=context.centres.device)

    def __call__(self, context, tie_break: Optional[torch.Tensor] = None):
        cfg = self.cfg
        pin = self.space.pin(context.start, context.goal)
        with torch.no_grad():
            s0 = self.proposal(context).to(context.centres.dtype)                # (B, D)
        eps = self.tie_break(context, ~pin.mask) if tie_break is None else tie_break
        init = s0 + eps
        ctx = context.with_anchor(init if cfg.anchor_to == "init" else s0)
        if self.energy is None or cfg.steps == 0:
            state = torch.where(pin.mask.to(s0.device), pin.values.to(s0), init)
            stats = None
            diverged = ~torch.isfinite(state).all(1)
        else:
            state, stats = settle(s0, ctx, self.energy, steps=cfg.steps, lr=cfg.lr, tie_break=eps,
                                  clip=cfg.clip, pin=pin, grad=cfg.grad, record=self.record, tol=cfg.tol,
                                  step_hook=self.step_hook)
            diverged = stats.diverged
        info = {"diverged": diverged, "state": state, "init": init, "stats": stats, "context": ctx}
        if stats is not None:
            info["energy"] = stats.energy
        return self.space.decode(state), info
