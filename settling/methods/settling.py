"""Settling as a method: proposal -> one-time tie-break -> ``settle`` on E = constraint + anchor.

``Settling`` is task-agnostic. It is handed a state space, a proposal ``pi(c) -> (B, D)``, a
constraint energy (analytic or learned, or ``None``) and one ``OperatorConfig``; the paper's
E_total adds the anchor lam_anchor |s - a|^2. The tie-break is drawn once, before the descent,
from one of two streams:

- ``seeded`` (the paper's protocol): for context seed i, the interior coordinates get
  ``numpy.random.default_rng(i + tie_break_offset).normal(0, sigma)``, so a context's result does
  not depend on which batch it is in;
- ``generator``: ``sigma * randn`` from the generator the harness hands the method, for tasks whose
  evaluation draws repeat a context several times (slalom's coverage draws).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, Optional

import numpy as np
import torch

from settling.energies.base import EnergySum, ProposalAnchor, energy_and_grad
from settling.errors import ConfigError, require
from settling.logs import get_logger
from settling.methods.base import Method, MethodOutput
from settling.operator import check_settle_args, settle
from settling.states import StateSpace

TIE_BREAKS = ("seeded", "generator")
TIE_BREAK_WHERE = ("all", "symmetric")
# The ranges the experiments here ran the operator in; a value outside is legal, and warned about.
VALIDATED = {"lr": (1e-4, 0.05), "sigma": (0.0, 0.5), "steps": (0, 5000), "clip": (0.1, 10.0)}
log = get_logger(__name__)
_warned: set = set()          # each out-of-range value is warned about once per process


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
    tie_break: str = "seeded"      # 'seeded' (context seed i -> default_rng(i + offset)) or 'generator'
    tie_break_offset: int = 30000  # the seeded tie-break stream for context seed i is default_rng(i + offset)
    # Where the tie-break goes. 'all' (the released code): on every context. 'symmetric' (the paper's
    # Algorithm 1 and eq. (5): epsilon "only when an initialization lies at an exactly symmetric saddle"): only
    # on contexts whose proposal is a stationary point of the constraint energy, |grad E(pi(c))| < tie_break_tol
    # (pinned coordinates excluded); every other context starts at pi(c) exactly.
    tie_break_where: str = "all"
    tie_break_tol: float = 1e-6


def operator_config(cfg) -> OperatorConfig:
    """The typed OperatorConfig of a config's ``operator`` block."""
    from omegaconf import OmegaConf
    return OperatorConfig(**OmegaConf.to_container(cfg.operator, resolve=True))


def validate_operator_config(cfg, prefix: str = "operator") -> None:
    """Check every operator value; each error names ``<prefix>.<key>``."""
    try:
        check_settle_args(cfg.steps, cfg.lr, cfg.clip, cfg.tol)
    except ValueError as err:
        raise ConfigError(f"{prefix}.{err}") from None
    require(cfg.state in ("spline", "waypoints"), f"{prefix}.state", "'spline' or 'waypoints'", cfg.state)
    for key in ("lr", "sigma", "lam_obs", "lam_anchor", "lam_smooth", "tol"):
        require(math.isfinite(getattr(cfg, key)), f"{prefix}.{key}", "finite", getattr(cfg, key))
    require(cfg.clip is None or math.isfinite(cfg.clip), f"{prefix}.clip", "finite or null", cfg.clip)
    require(cfg.sigma >= 0, f"{prefix}.sigma", ">= 0", cfg.sigma)
    require(cfg.anchor_to in ("init", "proposal"), f"{prefix}.anchor_to", "'init' or 'proposal'", cfg.anchor_to)
    require(cfg.grad in ("auto", "autograd"), f"{prefix}.grad", "'auto' or 'autograd'", cfg.grad)
    require(cfg.tie_break in TIE_BREAKS, f"{prefix}.tie_break", f"one of {TIE_BREAKS}", cfg.tie_break)
    require(cfg.tie_break_where in TIE_BREAK_WHERE, f"{prefix}.tie_break_where", f"one of {TIE_BREAK_WHERE}",
            cfg.tie_break_where)
    require(cfg.tie_break_tol >= 0, f"{prefix}.tie_break_tol", ">= 0", cfg.tie_break_tol)
    for key in ("lam_obs", "lam_anchor", "lam_smooth"):
        require(getattr(cfg, key) >= 0, f"{prefix}.{key}", ">= 0", getattr(cfg, key))
    for key, (lo, hi) in VALIDATED.items():
        v = getattr(cfg, key)
        if v is not None and not lo <= v <= hi and (prefix, key, v) not in _warned:
            _warned.add((prefix, key, v))
            log.warning("%s.%s=%g is outside what this operator was validated for [%g, %g]; expect instability",
                        prefix, key, v, lo, hi)


def seeded_tie_break(seeds, sigma: float, interior: torch.Tensor, *, offset: int = 30000,
                     dtype=torch.float64, device=None) -> torch.Tensor:
    """The released one-time tie-break: for context seed i, the interior coordinates get
    ``default_rng(i + offset).normal(0, sigma, n_interior)``; pinned coordinates get 0."""
    if sigma < 0:
        raise ValueError(f"tie-break sigma must be >= 0, got {sigma}")
    interior = interior.cpu().numpy().astype(bool)
    eps = np.zeros((len(seeds), interior.size))
    for b, seed in enumerate(seeds):
        eps[b, interior] = np.random.default_rng(int(seed) + offset).normal(0.0, sigma, int(interior.sum()))
    return torch.as_tensor(eps, dtype=dtype, device=device)


def is_learned(module) -> bool:
    """A learned component has parameters; analytic energies and proposals have none."""
    return isinstance(module, torch.nn.Module) and any(True for _ in module.parameters())


class Settling(Method):
    """proposal(c) + tie-break, then ``settle`` on E = constraint + anchor (the paper's E_total).

    ``constraint=None`` leaves only the anchor, whose minimum is the initial state: the proposal
    passes through unchanged (the 'energy = none' row of the learned grid).
    """

    def __init__(self, space: StateSpace, proposal: Callable, constraint: Optional[Callable], cfg,
                 *, record: bool = False, step_hook: Optional[Callable] = None):
        validate_operator_config(cfg)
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

    def tie_break(self, context, interior: torch.Tensor, generator=None) -> torch.Tensor:
        """(B, D) one-time tie-break, zero on the pinned coordinates."""
        cfg, dtype = self.cfg, context.centres.dtype
        if cfg.tie_break == "seeded":
            return seeded_tie_break(context.seeds.tolist(), cfg.sigma, interior, offset=cfg.tie_break_offset,
                                    dtype=dtype, device=context.centres.device)
        if generator is None:
            raise ConfigError("operator.tie_break=generator needs the harness to pass the method a generator")
        noise = torch.randn(len(context), self.space.dim, generator=generator, dtype=torch.float64)
        return (cfg.sigma * noise * interior.to(torch.float64)).to(dtype)

    def at_saddle(self, s0: torch.Tensor, context, pin) -> torch.Tensor:
        """(B,) bool: the proposal is a stationary point of the constraint energy, |grad E(pi(c))| <
        ``tie_break_tol`` over the free coordinates (the test of ``tie_break_where='symmetric'``). With no
        constraint the energy is the anchor alone, stationary at the proposal, so every context passes."""
        if self.constraint is None:
            return torch.ones(len(s0), dtype=torch.bool, device=s0.device)
        mask = pin.mask.to(s0.device)
        s = torch.where(mask, pin.values.to(s0), s0)
        _, g = energy_and_grad(self.constraint, s, context.with_anchor(s), self.cfg.grad)
        return torch.linalg.vector_norm(g.masked_fill(mask, 0.0), dim=1) < self.cfg.tie_break_tol

    def net_evals(self, proposal_evals: Optional[float] = None) -> float:
        """Network evaluations per context: the proposal's (``proposal_evals`` when the initial states
        came from elsewhere), plus one per step on a learned energy."""
        proposal = float(getattr(self.proposal, "net_evals", 1.0 if is_learned(self.proposal) else 0.0)
                         if proposal_evals is None else proposal_evals)
        steps = self.cfg.steps if self.energy is not None else 0
        return proposal + (steps if is_learned(self.constraint) else 0)

    def __call__(self, context, generator: Optional[torch.Generator] = None, *,
                 tie_break: Optional[torch.Tensor] = None) -> MethodOutput:
        """``tie_break`` (B, D) replaces the configured stream; only the released figures' own
        diagnostics use it (the dynamics and ambiguity figures draw from one shared stream)."""
        with torch.no_grad():
            s0 = self.proposal(context).to(context.centres.dtype)                # (B, D)
        return self.relax(s0, context, generator, tie_break=tie_break)

    def relax(self, s0: torch.Tensor, context, generator: Optional[torch.Generator] = None, *,
              tie_break: Optional[torch.Tensor] = None, proposal_evals: Optional[float] = None) -> MethodOutput:
        """The tie-break and the descent from given initial states ``s0`` (B, D); ``proposal_evals``
        (per context) replaces the proposal's in the count of network evaluations."""
        cfg = self.cfg
        pin = self.space.pin(context.start, context.goal)
        eps = self.tie_break(context, ~pin.mask, generator) if tie_break is None else tie_break
        saddle = None
        if cfg.tie_break_where == "symmetric":
            saddle = self.at_saddle(s0, context, pin)                          # (B,)
            eps = eps * saddle.to(eps.dtype)[:, None]
        init = s0 + eps
        ctx = context.with_anchor(init if cfg.anchor_to == "init" else s0)
        if self.energy is None:
            state = torch.where(pin.mask.to(s0.device), pin.values.to(s0), init)
            stats = None
            diverged = ~torch.isfinite(state).all(1)
        else:
            state, stats = settle(s0, ctx, self.energy, steps=cfg.steps, lr=cfg.lr, tie_break=eps,
                                  clip=cfg.clip, pin=pin, grad=cfg.grad, record=self.record, tol=cfg.tol,
                                  step_hook=self.step_hook)
            diverged = stats.diverged
        info = {"state": state, "init": init, "stats": stats, "context": ctx}
        if saddle is not None:
            info["tie_broken"] = saddle
        if stats is not None:
            info["energy"] = stats.energy
        steps = cfg.steps if self.energy is not None else 0
        return MethodOutput(self.space.decode(state), diverged, net_evals=self.net_evals(proposal_evals),
                            grad_evals=steps, info=info)


class MultiStartSettling(Method):
    """Settling from ``starts`` samples of a mode-preserving model per context, the lowest energy kept.

    The sampler (an MDN or a DDPM: ``proposal.sample(context, generator[, steps])``) draws ``starts``
    initial states per context; all of them are settled in one batch on the same energy (the
    constraint, plus the anchor when ``lam_anchor > 0``), and the one whose final energy is lowest
    is returned. No validity oracle is used. With ``operator.steps = 0`` nothing moves: this is
    best-of-N selection of the sampler's draws by the energy (the baselines' best-of-N).

    Network evaluations per context: starts x (the sampler's + steps on a learned energy + 1 for the
    final energy that selects). ``info['all_paths']`` (B, starts, N, 2) and ``info['all_diverged']``
    hold every settled start, for coverage and oracle diagnostics.
    """

    stochastic = True

    def __init__(self, space: StateSpace, proposal, constraint, cfg, *, starts: int = 8,
                 sample_steps: Optional[int] = None, step_hook: Optional[Callable] = None):
        if int(starts) < 1:
            raise ConfigError(f"starts must be >= 1, got {starts}")
        if not hasattr(proposal, "sample"):
            raise ConfigError(f"a multi-start proposal must be a sampler (an MDN or a DDPM), got {type(proposal).__name__}")
        if constraint is None:
            raise ConfigError("multi-start Settling selects by the energy: it needs a constraint")
        self.space, self.sampler, self.starts, self.sample_steps = space, proposal, int(starts), sample_steps
        self.settling = Settling(space, proposal, constraint, cfg, step_hook=step_hook)
        self.cfg = self.settling.cfg

    @property
    def constraint(self):
        return self.settling.constraint

    def variant(self, *, starts: Optional[int] = None, sample_steps: Optional[int] = None,
                step_hook: Optional[Callable] = None, **operator):
        return MultiStartSettling(self.space, self.sampler, self.settling.constraint, replace(self.cfg, **operator),
                                  starts=self.starts if starts is None else starts,
                                  sample_steps=self.sample_steps if sample_steps is None else sample_steps,
                                  step_hook=step_hook)

    def __call__(self, context, generator: Optional[torch.Generator] = None) -> MethodOutput:
        B, N = len(context), self.starts
        rep = context[torch.arange(B, device=context.centres.device).repeat_interleave(N)]
        kw = {} if self.sample_steps is None else {"steps": int(self.sample_steps)}
        with torch.no_grad():
            s0, sampler_evals = self.sampler.sample(rep, generator, **kw)
        s0 = s0.to(context.centres.dtype)
        out = self.settling.relax(s0, rep, generator, proposal_evals=float(sampler_evals))
        stats = out.info["stats"]
        final = stats.energy[:, -1].clone()
        final[out.diverged | ~torch.isfinite(final)] = float("inf")
        pick = final.reshape(B, N).argmin(1)                                      # lowest energy, first on ties
        rows = torch.arange(B, device=pick.device) * N + pick
        paths = out.paths.reshape(B, N, *out.paths.shape[1:])
        state = out.info["state"][rows]
        info = {"state": state, "start": s0[rows], "energy": final.reshape(B, N), "picked": pick,
                "all_paths": paths, "all_diverged": out.diverged.reshape(B, N), "context": context,
                "settled": out.info}
        per_start = out.net_evals + (1.0 if is_learned(self.settling.constraint) else 0.0)
        return MethodOutput(out.paths[rows], out.diverged[rows], net_evals=N * per_start,
                            grad_evals=N * out.grad_evals, info=info)
