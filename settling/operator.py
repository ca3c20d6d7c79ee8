"""The settling operator: the paper's Algorithm 1, batched over contexts.

    s(0) = proposal + tie_break                 # one-time tie-break, never re-injected
    for k in 0 .. K-1:
        g = grad_s E(s(k), c)                   # analytic when the energy has one, else autograd
        g[pinned] = 0
        g = g * min(1, clip / |g|)              # optional per-sample global-norm clip
        s(k+1) = Proj(s(k) - lr * g)            # optional projection, then pinned coords reset

The energy is any callable ``E(state (B, D), context) -> (B,)``; analytic energies and learned
critics are interchangeable. ``settle`` returns the final state and a ``SettleStats`` of
per-sample tensors. Nothing in the loop synchronises with the host, and recording the
trajectory is off unless asked for.

``OperatorConfig`` is the one config type of the operator, shared by every caller (``Settling``,
the slalom planner, the sensor and semantic tasks, the figures); it checks its own values.
``seeded_tie_break`` is the released tie-break stream: context seed i draws from default_rng(i + offset).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Callable, Optional

import numpy as np
import torch

from settling.energies.base import energy_and_grad
from settling.errors import require
from settling.states import Pin

TIE_BREAKS = ("seeded", "generator")
TIE_BREAK_WHERE = ("all", "symmetric")


@dataclass
class OperatorConfig:
    """The settling operator's knobs, with the paper's released values as defaults."""

    steps: int = 120               # gradient steps of the relaxation
    lr: float = 0.025              # step size
    sigma: float = 0.30            # std of the one-time tie-break on the free coordinates
    clip: Optional[float] = 2.0    # per-sample global-norm gradient clip (null: off)
    lam_anchor: float = 0.05       # weight of the anchor term lam |s - a|^2 (0: none)
    anchor_to: str = "init"        # 'init': anchor to the tie-broken state (released); 'proposal': to pi(c)
    grad: str = "auto"             # 'auto' (the energy's analytic gradient when it has one) or 'autograd'
    tol: float = 1e-3              # converged: final gradient norm below tol
    tie_break: str = "seeded"      # 'seeded' (context seed i -> default_rng(i + offset)) or 'generator'
    tie_break_offset: int = 30000  # the seeded stream of context seed i is default_rng(i + tie_break_offset)
    # Where the tie-break goes. 'all' (the released code): on every context. 'symmetric' (the paper's
    # Algorithm 1 and eq. (5): epsilon "only when an initialization lies at an exactly symmetric saddle"): only
    # on contexts whose proposal is a stationary point of the constraint energy, |grad E(pi(c))| < tie_break_tol
    # (pinned coordinates excluded); every other context starts at pi(c) exactly.
    tie_break_where: str = "all"   # 'all' (released) or 'symmetric' (only at a stationary proposal, the paper's rule)
    tie_break_tol: float = 1e-6    # 'symmetric': |grad E(pi(c))| below this is a stationary proposal
    # The stopping rule: every check_every steps, a path whose free-coordinate gradient norm is below stop_tol
    # stops (the others go on, up to the cap `steps`). null: every path runs all `steps`.
    stop_tol: Optional[float] = None   # stop a path once |grad E| < stop_tol (null: run all steps; steps is the cap)
    check_every: int = 10          # steps between two checks of the stopping rule
    # Backtracking (Armijo): each path's step is halved, at most max_halvings times, until the energy falls by at
    # least armijo x the step x <g, applied>; the lemma's step-size condition then holds wherever E is smooth.
    line_search: bool = False      # backtracking (Armijo) on each path's step
    armijo: float = 1e-4           # the sufficient-decrease constant of the line search
    max_halvings: int = 10         # the most times a step is halved
    # With line_search and stop_tol: a path whose step at the end of a round found no sufficient decrease at any
    # halving also stops (its energy, in the critic's float32, cannot resolve a descent there: a stall).
    stop_on_stall: bool = False    # stop a path whose line search stalls (see above)

    def __post_init__(self):
        check_settle_args(self.steps, self.lr, self.clip, self.tol)
        for key in ("lr", "sigma", "lam_anchor", "tol"):
            require(math.isfinite(getattr(self, key)), key, "finite", getattr(self, key))
        require(self.clip is None or math.isfinite(self.clip), "clip", "finite or null", self.clip)
        require(self.sigma >= 0, "sigma", ">= 0", self.sigma)
        require(self.lam_anchor >= 0, "lam_anchor", ">= 0", self.lam_anchor)
        require(self.anchor_to in ("init", "proposal"), "anchor_to", "'init' or 'proposal'", self.anchor_to)
        require(self.grad in ("auto", "autograd"), "grad", "'auto' or 'autograd'", self.grad)
        require(self.tie_break in TIE_BREAKS, "tie_break", f"one of {TIE_BREAKS}", self.tie_break)
        require(self.tie_break_where in TIE_BREAK_WHERE, "tie_break_where", f"one of {TIE_BREAK_WHERE}",
                self.tie_break_where)
        require(self.tie_break_tol >= 0, "tie_break_tol", ">= 0", self.tie_break_tol)
        require(self.stop_tol is None or (math.isfinite(self.stop_tol) and self.stop_tol > 0), "stop_tol",
                "null or > 0", self.stop_tol)
        require(isinstance(self.check_every, int) and self.check_every >= 1, "check_every", "an integer >= 1",
                self.check_every)
        require(0 < self.armijo < 1, "armijo", "in (0, 1)", self.armijo)
        require(isinstance(self.max_halvings, int) and self.max_halvings >= 1, "max_halvings", "an integer >= 1",
                self.max_halvings)


# Options added after models were first trained, each with the value that reproduces the behaviour from
# before it: a reuse record (what a trained model depends on) leaves an option out at that value, so adding
# one stales no trained model, while turning it on does.
NEUTRAL = {"stop_on_stall": False}


def operator_record(op) -> dict:
    """The operator config (an OperatorConfig or its dict) as a reuse record: less the options at NEUTRAL."""
    d = asdict(op) if not isinstance(op, dict) else dict(op)
    return {k: v for k, v in d.items() if not (k in NEUTRAL and v == NEUTRAL[k])}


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


@dataclass
class SettleStats:
    """Per-sample statistics of one settling run (B = batch, K = steps)."""

    energy: torch.Tensor                 # (B, K+1) energy at s(0) .. s(K)
    grad_norm: torch.Tensor              # (B, K)   norm of the pinned, unclipped gradient at s(0) .. s(K-1)
    converged: torch.Tensor              # (B,) bool: final gradient norm below ``tol``
    diverged: torch.Tensor               # (B,) bool: any NaN or inf in the state, energy or gradient
    final_grad_norm: torch.Tensor        # (B,) gradient norm at s(K)
    trajectory: Optional[torch.Tensor] = None  # (K+1, B, D) when ``record=True``
    steps_used: Optional[torch.Tensor] = None  # (B,) int64 steps each path ran (with a stopping rule; else all K)
    stopped: Optional[torch.Tensor] = None     # (B,) bool: stopped by the tolerance (or a stall) before the cap
    stalled: Optional[torch.Tensor] = None     # (B,) bool: the last step's line search failed at every halving

    @staticmethod
    def cat(parts: list["SettleStats"]) -> "SettleStats":
        """Join the stats of consecutive batch chunks."""
        def join(f, dim=0):
            return None if getattr(parts[0], f) is None else torch.cat([getattr(p, f) for p in parts], dim=dim)
        return SettleStats(*(join(f) for f in ("energy", "grad_norm", "converged", "diverged", "final_grad_norm")),
                           trajectory=join("trajectory", 1), steps_used=join("steps_used"), stopped=join("stopped"),
                           stalled=join("stalled"))


def check_settle_args(steps, lr, clip, tol):
    """ConfigError (a ValueError) naming the first bad argument of ``settle``."""
    require(isinstance(steps, (int, np.integer)) and not isinstance(steps, bool) and steps >= 0, "steps",
            "a non-negative integer", steps)
    require(lr > 0, "lr", "> 0 (the step size)", lr)
    require(clip is None or clip > 0, "clip", "> 0 or null", clip)
    require(tol >= 0, "tol", ">= 0", tol)


def settle(
    state0: torch.Tensor,
    context,
    energy: Callable,
    *,
    steps: int,
    lr: float,
    tie_break: Optional[torch.Tensor] = None,
    clip: Optional[float] = None,
    pin: Optional[Pin] = None,
    project: Optional[Callable[[torch.Tensor], torch.Tensor]] = None,
    grad: str = "auto",
    record: bool = False,
    tol: float = 1e-3,
    step_hook: Optional[Callable] = None,
    chunk: Optional[int] = 1024,
    stop_tol: Optional[float] = None,
    check_every: int = 10,
    line_search: bool = False,
    armijo: float = 1e-4,
    max_halvings: int = 10,
    stop_on_stall: bool = False,
) -> tuple[torch.Tensor, SettleStats]:
    """Relax ``state0`` (B, D) on ``energy`` for ``steps`` gradient steps of size ``lr``.

    ``tie_break`` (B, D) is added once to the initial state. ``pin`` holds coordinates fixed.
    ``project`` maps a state onto simple domain bounds after each step. ``grad`` is 'auto'
    (the energy's analytic gradient when it has one) or 'autograd'.
    ``step_hook(k, s, g, g_applied, context)``, if given, is called at each step with the state,
    its pinned unclipped gradient and the direction actually applied (after clipping), for
    diagnostics such as gradient alignment; it must not modify its arguments.

    Samples are independent, so a batch larger than ``chunk`` is settled ``chunk`` contexts at a
    time: the working set then stays in cache, which is several times faster on a CPU for large
    batches (``context`` must support slicing, ``context[i:j]``). The results agree with one
    whole-batch run to rounding error, not always bit for bit: BLAS picks its kernel by matrix
    shape. The same call is always bit-identical on CPU.

    ``line_search``: backtracking (Armijo). Each path's step lr * applied is halved, at most ``max_halvings``
    times, until E(s+) <= E(s) - armijo * (its step) * <g, applied>; the step hook sees the step taken.
    ``stats.stalled`` marks the paths whose last step failed that test at every halving.

    ``stop_tol``: the stopping rule. The paths run in rounds of ``check_every`` steps; after each round a
    path whose pinned gradient norm is below ``stop_tol`` stops and the others go on, up to ``steps`` in
    all (the cap). A stopped path keeps its state, so its energy and gradient-norm histories are held at
    their last values; ``stats.steps_used`` says how many steps each path ran. ``stop_on_stall`` (with
    ``line_search``) also stops a path whose last step of a round stalled (``stats.stalled``): no halving
    gave a decrease the energy resolves, so the path had stopped moving.
    """
    check_settle_args(steps, lr, clip, tol)
    if state0.ndim != 2:
        raise ValueError(f"state0 must be (B, D), got shape {tuple(state0.shape)}")
    if stop_tol is not None:
        if step_hook is not None or record:
            raise ValueError("the stopping rule (stop_tol) runs the paths in rounds; it takes no step_hook or record")
        return _settle_until(state0, context, energy, steps=steps, lr=lr, tie_break=tie_break, clip=clip, pin=pin,
                             project=project, grad=grad, tol=tol, chunk=chunk, stop_tol=stop_tol,
                             check_every=check_every, line_search=line_search, armijo=armijo,
                             max_halvings=max_halvings, stop_on_stall=stop_on_stall)
    B, D = state0.shape
    if chunk is not None and B > chunk and step_hook is None:
        parts = [settle(state0[i:i + chunk], None if context is None else context[i:i + chunk], energy,
                        steps=steps, lr=lr, tie_break=None if tie_break is None else tie_break[i:i + chunk],
                        clip=clip, pin=pin, project=project, grad=grad, record=record, tol=tol, chunk=None,
                        line_search=line_search, armijo=armijo, max_halvings=max_halvings)
                 for i in range(0, B, chunk)]
        return torch.cat([p[0] for p in parts]), SettleStats.cat([p[1] for p in parts])
    s = state0.detach().clone()
    if tie_break is not None:
        if tie_break.shape != s.shape:
            raise ValueError(f"tie_break must match the state's shape {tuple(s.shape)}, got {tuple(tie_break.shape)}")
        s = s + tie_break
    if pin is not None:
        mask = pin.mask.to(s.device)                                  # (D,)
        values = pin.values.to(device=s.device, dtype=s.dtype).expand(B, D)
        s = torch.where(mask, values, s)

    energies = s.new_empty(steps + 1, B)     # step-major so each step writes one contiguous row
    grad_norms = s.new_empty(steps, B)
    traj = s.new_empty(steps + 1, B, D) if record else None
    stalled = torch.zeros(B, dtype=torch.bool, device=s.device) if line_search else None

    for k in range(steps):
        if record:
            traj[k] = s
        e, g = energy_and_grad(energy, s, context, grad)
        if pin is not None:
            g = g.masked_fill(mask, 0.0)
        gn = torch.linalg.vector_norm(g, dim=1)                       # (B,)
        energies[k] = e
        grad_norms[k] = gn
        applied = g if clip is None else g * torch.clamp(clip / gn, max=1.0).unsqueeze(1)  # rescale where |g| > clip
        if line_search:
            t, stalled = backtrack(energy, s, e, g, applied, context, lr, armijo, max_halvings)
            applied = applied * t[:, None]
        if step_hook is not None:
            step_hook(k, s, g, applied, context)
        s = s - lr * applied
        if project is not None:
            s = project(s)
        if pin is not None:
            s = torch.where(mask, values, s)

    e, g = energy_and_grad(energy, s, context, grad)
    if pin is not None:
        g = g.masked_fill(mask, 0.0)
    final_gn = torch.linalg.vector_norm(g, dim=1)
    energies[steps] = e
    if record:
        traj[steps] = s
    bad = ~(torch.isfinite(energies).all(0) & torch.isfinite(grad_norms).all(0)
            & torch.isfinite(s).all(1) & torch.isfinite(final_gn))
    stats = SettleStats(energy=energies.T, grad_norm=grad_norms.T, converged=(final_gn < tol) & ~bad,
                        diverged=bad, final_grad_norm=final_gn, trajectory=traj, stalled=stalled)
    return s, stats


def backtrack(energy, s, e, g, applied, context, lr, armijo, max_halvings) -> tuple[torch.Tensor, torch.Tensor]:
    """(B,) the factor t in {1, 1/2, ...} of each path's step: the first with E(s - t lr applied) <= E(s) -
    armijo t lr <g, applied>, else the smallest tried; and (B,) bool, the paths for which no t passed.
    Only the paths still failing are evaluated again."""
    t = torch.ones(len(s), dtype=s.dtype, device=s.device)
    slope = (g * applied).sum(1)                                       # (B,) >= 0
    todo = torch.arange(len(s), device=s.device)
    with torch.no_grad():
        for _ in range(max_halvings):
            trial = s[todo] - (t[todo] * lr)[:, None] * applied[todo]
            sub = None if context is None else context[todo]
            ok = energy(trial, sub) <= e[todo] - armijo * t[todo] * lr * slope[todo]
            todo = todo[~ok]
            if not len(todo):
                break
            t[todo] = t[todo] / 2
    failed = torch.zeros(len(s), dtype=torch.bool, device=s.device)
    failed[todo] = True
    return t, failed


def _settle_until(state0, context, energy, *, steps, lr, tie_break, clip, pin, project, grad, tol, chunk, stop_tol,
                  check_every, line_search=False, armijo=1e-4, max_halvings=10,
                  stop_on_stall=False) -> tuple[torch.Tensor, SettleStats]:
    """``settle`` in rounds of ``check_every`` steps on the paths still moving (see ``settle``'s ``stop_tol``)."""
    B = state0.shape[0]
    s = state0.detach().clone()
    energies = s.new_empty(B, steps + 1)
    grad_norms = s.new_zeros(B, steps)
    final_gn = s.new_zeros(B)
    diverged = torch.zeros(B, dtype=torch.bool, device=s.device)
    ran = torch.zeros(B, dtype=torch.long, device=s.device)
    stalled = torch.zeros(B, dtype=torch.bool, device=s.device)
    active = torch.arange(B, device=s.device)
    done = 0
    while done < steps and len(active):
        n = min(check_every, steps - done)
        eps = None if tie_break is None or done else tie_break[active]          # the tie-break is one-time
        out, st = settle(s[active], None if context is None else context[active], energy, steps=n, lr=lr,
                         tie_break=eps, clip=clip, pin=pin, project=project, grad=grad, tol=tol, chunk=chunk,
                         line_search=line_search, armijo=armijo, max_halvings=max_halvings)
        s[active] = out
        energies[active, done:done + n + 1] = st.energy
        grad_norms[active, done:done + n] = st.grad_norm
        final_gn[active] = st.final_grad_norm
        diverged[active] |= st.diverged
        ran[active] += n
        done += n
        moving = (st.final_grad_norm >= stop_tol) & ~st.diverged
        if stop_on_stall and st.stalled is not None:
            stalled[active] = moving & st.stalled
            moving = moving & ~st.stalled
        active = active[moving]
    if steps == 0:                                  # nothing ran: the energy and gradient at the start
        out, st = settle(s, context, energy, steps=0, lr=lr, tie_break=tie_break, clip=clip, pin=pin, grad=grad,
                         tol=tol, chunk=chunk)
        s, energies, final_gn, diverged = out, st.energy, st.final_grad_norm, st.diverged
    k = torch.arange(steps + 1, device=s.device)
    held = k[None] > ran[:, None]                   # after a path stopped: its last values
    energies = torch.where(held, energies.gather(1, ran[:, None]), energies)
    grad_norms = torch.where(held[:, 1:], final_gn[:, None], grad_norms)
    stats = SettleStats(energy=energies, grad_norm=grad_norms, converged=(final_gn < tol) & ~diverged,
                        diverged=diverged, final_grad_norm=final_gn, steps_used=ran, stopped=(ran < steps) & ~diverged,
                        stalled=stalled & (ran < steps))
    return s, stats
