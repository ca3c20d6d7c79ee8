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
from settling.operator import OperatorConfig, SettleStats, seeded_tie_break, settle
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


def pick_start(energy: torch.Tensor, free: Optional[torch.Tensor] = None) -> torch.Tensor:
    """(B,) the start kept per context from final energies (B, N) (inf: diverged): the lowest energy, first on
    ties; with ``free`` (B, N), a verdict's feasible starts, the lowest among those (a diverged start is never
    feasible), and the lowest of all where none is."""
    pick = energy.argmin(1)
    if free is None:
        return pick
    free = free & torch.isfinite(energy)
    among = torch.where(free, energy, torch.full_like(energy, float("inf"))).argmin(1)
    return torch.where(free.any(1), among, pick)


class MultiStartSettling(Method):
    """Settling from ``starts`` samples of a mode-preserving model per context, the lowest energy kept.

    The sampler (an MDN or a DDPM: ``proposal.sample(context, generator[, steps])``) draws ``starts``
    initial states per context; all of them are settled in one batch on the same energy (the
    constraint, plus the anchor when ``lam_anchor > 0``), and the one whose final energy is lowest
    is returned. No validity oracle is used. With ``operator.steps = 0`` nothing moves: this is
    best-of-N selection of the sampler's draws by the energy (the baselines' best-of-N).

    ``verdict`` (optional): a model's prediction of which settled states are feasible,
    ``verdict(states, contexts) -> (M,) bool``, such as the geometry an energy is built on. Then the
    lowest energy among the starts it predicts feasible is returned (the lowest of all where it
    predicts none), as trajectory optimisers choose among restarts by their own collision model.

    ``rounds`` (with a verdict): the contexts where the verdict calls none of a round's starts feasible
    draw and settle ``starts`` more, up to ``rounds`` rounds, so compute goes where the first starts failed.
    The pick is over every start settled. A recorded run (``record=True``, the diagnostics) settles one round.

    Network evaluations per context: the mean number of starts settled x (the sampler's + steps on a
    learned energy + 1 for the final energy that selects). ``info['all_paths']`` (B, starts x rounds, N, 2),
    ``info['all_diverged']`` and ``info['ran']`` (which starts were settled; the others are NaN and count as
    diverged) hold every start, for coverage and oracle diagnostics.
    """

    stochastic = True

    def __init__(self, space: StateSpace, proposal, constraint, cfg, *, starts: int = 8, rounds: int = 1,
                 sample_steps: Optional[int] = None, verdict: Optional[Callable] = None,
                 step_hook: Optional[Callable] = None, record: bool = False):
        for key, value in (("starts", starts), ("rounds", rounds)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ConfigError(f"{key} must be an integer >= 1, got {value!r}")
        if not hasattr(proposal, "sample"):
            raise ConfigError(f"a multi-start proposal must be a sampler (an MDN or a DDPM), got {type(proposal).__name__}")
        if constraint is None:
            raise ConfigError("multi-start Settling selects by the energy: it needs a constraint")
        if verdict is not None and not callable(verdict):
            raise ConfigError(f"verdict must name a callable component (states, contexts) -> bool, got "
                              f"{type(verdict).__name__}")
        if rounds > 1 and verdict is None:
            raise ConfigError(f"rounds={rounds} needs a verdict: a context draws more starts where the verdict "
                              "calls none of its starts feasible")
        self.verdict, self.rounds = verdict, int(rounds)
        self.space, self.sampler, self.starts, self.sample_steps = space, proposal, int(starts), sample_steps
        self.settling = Settling(space, proposal, constraint, cfg, step_hook=step_hook, record=record)
        self.cfg = self.settling.cfg

    @property
    def constraint(self):
        return self.settling.constraint

    def variant(self, *, starts: Optional[int] = None, sample_steps: Optional[int] = None,
                step_hook: Optional[Callable] = None, record: bool = False, **operator):
        return MultiStartSettling(self.space, self.sampler, self.settling.constraint, replace(self.cfg, **operator),
                                  starts=self.starts if starts is None else starts, rounds=self.rounds,
                                  sample_steps=self.sample_steps if sample_steps is None else sample_steps,
                                  verdict=self.verdict, step_hook=step_hook, record=record)

    def compute_curve(self, sweep) -> list:
        """Over its starts at its steps, its steps at its starts, and the small (starts, steps) pairs; best-of-N
        selection (no steps) over its starts only. Sorted by network evaluations by the caller."""
        more = {"rounds": self.rounds} if self.rounds > 1 else {}
        if self.cfg.steps == 0:
            return [({"starts": n, **more}, self.variant(starts=n)) for n in sweep.starts]
        steps = self.cfg.steps
        points = [({"starts": n, "steps": steps, **more}, self.variant(starts=n)) for n in sweep.starts]
        for f in sweep.settle_fractions:
            n_steps = max(1, int(round(steps * f)))
            if n_steps != steps:
                points.append(({"starts": self.starts, "steps": n_steps, **more}, self.variant(steps=n_steps)))
        points += [({"starts": n, "steps": s, **more}, self.variant(starts=n, steps=s)) for n, s in sweep.small]
        return points

    def settle_round(self, context, generator) -> dict:
        """``starts`` draws per context, settled in one batch: per context (b, starts) final energies (inf where
        diverged), the verdict (or None), and the settled states, paths and initial states."""
        b, N = len(context), self.starts
        rep = context[torch.arange(b, device=context.device).repeat_interleave(N)]
        kw = {} if self.sample_steps is None else {"steps": int(self.sample_steps)}
        with torch.no_grad():
            s0, sampler_evals = self.sampler.sample(rep, generator, **kw)
        out = self.settling.relax(s0.to(context.dtype), rep, generator, proposal_evals=float(sampler_evals))
        final = out.info["stats"].energy[:, -1].clone()
        final[out.diverged | ~torch.isfinite(final)] = float("inf")
        free = None
        if self.verdict is not None:
            with torch.no_grad():
                free = torch.as_tensor(self.verdict(out.info["state"], rep), device=final.device).reshape(b, N)
        return {"out": out, "energy": final.reshape(b, N), "free": free, "rep": rep,
                "state": out.info["state"].reshape(b, N, -1), "start": s0.to(context.dtype).reshape(b, N, -1),
                "paths": out.paths.reshape(b, N, *out.paths.shape[1:]), "diverged": out.diverged.reshape(b, N)}

    def __call__(self, context, generator: Optional[torch.Generator] = None) -> MethodOutput:
        B, N = len(context), self.starts
        rounds = 1 if self.settling.record else self.rounds
        first = self.settle_round(context, generator)
        if rounds == 1:
            parts, ran = [first], torch.ones(B, N, dtype=torch.bool, device=first["energy"].device)
            keys = ("energy", "free", "state", "start", "paths", "diverged")
            whole = {k: first[k] for k in keys}
        else:
            parts, whole, ran = self.more_rounds(context, generator, first, rounds)
        pick = pick_start(whole["energy"], whole["free"])
        rows = torch.arange(B, device=pick.device)
        settled = first["out"].info if rounds == 1 else {"state": whole["state"].flatten(0, 1)}
        stats = SettleStats.cat([p["out"].info["stats"] for p in parts])
        info = {"state": whole["state"][rows, pick], "start": whole["start"][rows, pick], "energy": whole["energy"],
                "picked": pick, "verdict": whole["free"], "all_paths": whole["paths"],
                "all_diverged": whole["diverged"], "ran": ran, "context": context, "settled": settled, "stats": stats}
        learned = 1.0 if is_learned(self.settling.constraint) else 0.0
        settled_starts = [len(p["rep"]) for p in parts]
        net = sum(m * (p["out"].net_evals + learned) for m, p in zip(settled_starts, parts)) / B
        grad = sum(m * p["out"].grad_evals for m, p in zip(settled_starts, parts)) / B
        return MethodOutput(whole["paths"][rows, pick], whole["diverged"][rows, pick], net_evals=net,
                            grad_evals=grad, info=info)

    def more_rounds(self, context, generator, first: dict, rounds: int):
        """Rounds 2.. for the contexts whose verdict calls none of their starts feasible so far: the per-round
        parts, the (B, starts x rounds) tensors (NaN states, inf energy and diverged where not settled), ``ran``."""
        B, N = len(context), self.starts
        full = {"energy": (float("inf"),), "free": (False,), "diverged": (True,), "state": (float("nan"),),
                "start": (float("nan"),), "paths": (float("nan"),)}
        whole = {k: torch.full((B, N * rounds, *first[k].shape[2:]), v, dtype=first[k].dtype,
                               device=first[k].device) for k, (v,) in full.items()}
        ran = torch.zeros(B, N * rounds, dtype=torch.bool, device=first["energy"].device)
        todo, part, parts = torch.arange(B, device=ran.device), first, [first]
        for r in range(rounds):
            if r > 0:
                part = self.settle_round(context[todo], generator)
                parts.append(part)
            cols = slice(r * N, (r + 1) * N)
            for k in full:
                whole[k][todo, cols] = part[k]
            ran[todo, cols] = True
            todo = todo[~(part["free"] & torch.isfinite(part["energy"])).any(1)]
            if len(todo) == 0:
                break
        return parts, whole, ran
