"""Settling as a method: proposal -> one-time tie-break -> ``settle`` on E = constraint + anchor.

``Settling`` is task-agnostic. It is handed a state space (which knows the task's pinned
coordinates), a proposal ``pi(c) -> (B, D)``, a constraint energy (analytic or learned, or ``None``)
and one ``OperatorConfig``; the paper's E_total adds the anchor lam_anchor |s - a|^2. The tie-break
is drawn once, before the descent, from one of two streams:

- ``seeded`` (the paper's protocol): for context seed i, the interior coordinates get
  ``numpy.random.default_rng(i + tie_break_offset).normal(0, sigma)``, so a context's result does
  not depend on which batch it is in;
- ``generator``: ``sigma * randn`` from the generator the harness hands the method, for tasks whose
  evaluation draws repeat a context several times (slalom's coverage draws).
"""
from __future__ import annotations

from dataclasses import replace
from typing import Callable, Optional

import torch

from settling.energies.base import EnergySum, ProposalAnchor, energy_and_grad
from settling.errors import ConfigError
from settling.methods.base import Method, MethodOutput
from settling.operator import OperatorConfig, seeded_tie_break, settle
from settling.states import StateSpace


def is_learned(module) -> bool:
    """A learned component has parameters; analytic energies and proposals have none."""
    return isinstance(module, torch.nn.Module) and any(True for _ in module.parameters())


class Settling(Method):
    """proposal(c) + tie-break, then ``settle`` on E = constraint + anchor (the paper's E_total).

    ``constraint=None`` leaves only the anchor, whose minimum is the initial state: the proposal
    passes through unchanged (the 'energy = none' row of the learned grid).
    """

    def __init__(self, space: StateSpace, proposal: Callable, constraint: Optional[Callable], cfg: OperatorConfig,
                 *, record: bool = False, step_hook: Optional[Callable] = None):
        if not isinstance(cfg, OperatorConfig):
            raise TypeError(f"Settling takes an OperatorConfig, got {type(cfg).__name__}")
        self.space, self.proposal, self.constraint, self.cfg = space, proposal, constraint, cfg
        self.record, self.step_hook = record, step_hook
        terms = [] if constraint is None else [constraint]
        if cfg.lam_anchor > 0:
            terms.append(ProposalAnchor(cfg.lam_anchor))
        self.energy = EnergySum(terms) if terms else None
        self.stochastic = cfg.tie_break == "generator" and cfg.sigma > 0

    def variant(self, *, step_hook: Optional[Callable] = None, record: bool = False, **operator) -> "Settling":
        """The same proposal and constraint with some operator values changed (sweeps, diagnostics)."""
        return Settling(self.space, self.proposal, self.constraint, replace(self.cfg, **operator),
                        record=record, step_hook=step_hook)

    def compute_curve(self, sweep) -> list:
        """Over its settling steps: ``settle_fractions`` x the operator's steps (none without an energy: nothing moves)."""
        if self.energy is None:
            return []
        steps = sorted({max(1, int(round(self.cfg.steps * f))) for f in sweep.settle_fractions})
        return [({"steps": n}, self.variant(steps=n)) for n in steps]

    def tie_break(self, context, interior: torch.Tensor, generator=None) -> torch.Tensor:
        """(B, D) one-time tie-break, zero on the pinned coordinates."""
        cfg, dtype = self.cfg, context.dtype
        if cfg.tie_break == "seeded" and cfg.sigma == 0:       # the same zeros the stream would give, undrawn
            return torch.zeros(len(context), self.space.dim, dtype=dtype, device=context.device)
        if cfg.tie_break == "seeded":
            return seeded_tie_break(context.seeds.tolist(), cfg.sigma, interior, offset=cfg.tie_break_offset,
                                    dtype=dtype, device=context.device)
        if generator is None:
            raise ConfigError("operator.tie_break=generator needs the harness to pass the method a generator")
        noise = torch.randn(len(context), self.space.dim, generator=generator, dtype=torch.float64)
        return (cfg.sigma * noise * interior.to(torch.float64)).to(dtype)

    def at_saddle(self, s0: torch.Tensor, context) -> torch.Tensor:
        """(B,) bool: the proposal is a stationary point of the constraint energy, |grad E(pi(c))| <
        ``tie_break_tol`` over the free coordinates (the test of ``tie_break_where='symmetric'``). With no
        constraint the energy is the anchor alone, stationary at the proposal, so every context passes."""
        if self.constraint is None:
            return torch.ones(len(s0), dtype=torch.bool, device=s0.device)
        pin, s = self.space.pin, s0
        if pin is not None:
            s = torch.where(pin.mask.to(s0.device), pin.values.to(s0), s0)
        _, g = energy_and_grad(self.constraint, s, context.with_anchor(s), self.cfg.grad)
        if pin is not None:
            g = g.masked_fill(pin.mask.to(s0.device), 0.0)
        return torch.linalg.vector_norm(g, dim=1) < self.cfg.tie_break_tol

    def net_evals(self, proposal_evals: Optional[float] = None, steps: Optional[float] = None) -> float:
        """Network evaluations per context: the proposal's (``proposal_evals`` when the initial states
        came from elsewhere), plus one per step run on a learned energy (``steps``: the mean steps the paths
        ran, with the stopping rule; else the operator's)."""
        proposal = float(getattr(self.proposal, "net_evals", 1.0 if is_learned(self.proposal) else 0.0)
                         if proposal_evals is None else proposal_evals)
        if steps is None:
            steps = self.cfg.steps if self.energy is not None else 0
        return proposal + (steps if is_learned(self.constraint) else 0)

    def __call__(self, context, generator: Optional[torch.Generator] = None, *,
                 tie_break: Optional[torch.Tensor] = None) -> MethodOutput:
        """``tie_break`` (B, D) replaces the configured stream; only the released figures' own
        diagnostics use it (the dynamics and ambiguity figures draw from one shared stream)."""
        with torch.no_grad():
            s0 = self.proposal(context).to(context.dtype)                        # (B, D)
        return self.relax(s0, context, generator, tie_break=tie_break)

    def relax(self, s0: torch.Tensor, context, generator: Optional[torch.Generator] = None, *,
              tie_break: Optional[torch.Tensor] = None, proposal_evals: Optional[float] = None) -> MethodOutput:
        """The tie-break and the descent from given initial states ``s0`` (B, D); ``proposal_evals``
        (per context) replaces the proposal's in the count of network evaluations."""
        cfg, pin = self.cfg, self.space.pin
        eps = self.tie_break(context, self.space.interior(), generator) if tie_break is None else tie_break
        saddle = None
        if cfg.tie_break_where == "symmetric":
            saddle = self.at_saddle(s0, context)                               # (B,)
            eps = eps * saddle.to(eps.dtype)[:, None]
        init = s0 + eps
        ctx = context.with_anchor(init if cfg.anchor_to == "init" else s0)
        if self.energy is None:
            state = init if pin is None else torch.where(pin.mask.to(s0.device), pin.values.to(s0), init)
            stats = None
            diverged = ~torch.isfinite(state).all(1)
        else:
            stop = cfg.stop_tol if self.step_hook is None and not self.record else None   # diagnostics: every step
            state, stats = settle(s0, ctx, self.energy, steps=cfg.steps, lr=cfg.lr, tie_break=eps,
                                  clip=cfg.clip, pin=pin, grad=cfg.grad, record=self.record, tol=cfg.tol,
                                  step_hook=self.step_hook, stop_tol=stop, check_every=cfg.check_every,
                                  line_search=cfg.line_search, armijo=cfg.armijo, max_halvings=cfg.max_halvings,
                                  stop_on_stall=cfg.stop_on_stall)
            diverged = stats.diverged
        info = {"state": state, "init": init, "stats": stats, "context": ctx}
        if saddle is not None:
            info["tie_broken"] = saddle
        if stats is not None:
            info["energy"] = stats.energy
        steps = cfg.steps if self.energy is not None else 0
        if stats is not None and stats.steps_used is not None:   # the stopping rule: the steps actually run
            steps = float(stats.steps_used.double().mean())
        return MethodOutput(self.space.decode(state), diverged, net_evals=self.net_evals(proposal_evals, steps),
                            grad_evals=steps, info=info)
