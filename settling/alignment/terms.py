"""Lemma 2 applied to the energy Settling actually descends, and the learned energy's terms against the
analytic ones, read off a recorded run.

``descent_lemma`` takes a run's trajectory on a learned energy E and checks, step by step, the inexact-
gradient descent lemma on E itself in float64: the step applied was s+ = s - eta g~ with eta read off the
trajectory (lr x the clip factor, or what a line search accepted) and g~ the gradient the run computed (in
the critic's own float32); g is E's gradient in
float64, delta = |g~ - g| / |g|, L the largest |eigenvalue| of E's Hessian over the step (``points``
evenly spaced points of the segment, exact for small state dimensions). The lemma promises
E(s) - E(s+) >= eta [(1 - delta) - L eta (1 + delta)^2 / 2] |g|^2 when eta < 2 (1 - delta) / (L (1 + delta)^2).

``term_alignment`` compares gradients term by term (a learned constraint part against the analytic
barrier, a learned quality part against the analytic tension, the totals) on given states, split into
regions (colliding, margin, free): the cosine and the relative error of each pair, median and spread.
"""
from __future__ import annotations

import copy

import numpy as np
import torch

from settling.alignment.lemma import cosine, relative_error
from settling.alignment.lipschitz import segment_lipschitz
from settling.energies.base import energy_and_grad


def _quantiles(x: torch.Tensor) -> dict:
    x = x[torch.isfinite(x)].double().cpu().numpy()
    if x.size == 0:
        return {"median": None, "p10": None, "p90": None, "max": None, "n": 0}
    return {"median": float(np.median(x)), "p10": float(np.percentile(x, 10)), "p90": float(np.percentile(x, 90)),
            "max": float(x.max()), "n": int(x.size)}


def float64(energy):
    """A float64 copy of an energy (a learned critic keeps its weights in float32)."""
    return copy.deepcopy(energy).double()


def descent_lemma(energy, trajectory: torch.Tensor, context, *, free: torch.Tensor, points: int = 3,
                  every: int = 1, rtol: float = 1e-12, clip: float | None = None, lipschitz: str = "auto") -> dict:
    """Lemma 2 on ``energy`` along ``trajectory`` (T+1, M, D) of M paths in ``context`` (M contexts): every
    ``every``-th step (L: ``lipschitz.local_lipschitz``'s ``method``, 'auto' the exact Hessian up to 64 free
    coordinates and power iteration, a lower bound, above; 'exact' always). Returns eta L (max, p90), delta,
    and how many steps met the conditions and decreased by the promised amount; ``stable`` when the largest
    eta L is below 2 (the exact-gradient condition).
    With the operator's ``clip``: ``clip_active``, the share of checked steps whose gradient norm exceeded it."""
    e64 = float64(energy)
    T = trajectory.shape[0] - 1
    ks = torch.arange(0, T, every)
    s = trajectory[ks].double().flatten(0, 1)                                     # (len(ks) M, D)
    s_next = trajectory[ks + 1].double().flatten(0, 1)
    M = trajectory.shape[1]
    ctx = context[torch.arange(M).repeat(len(ks))]
    f = free.to(s).bool()
    e0, g = energy_and_grad(e64, s, ctx)
    e1, _ = energy_and_grad(e64, s_next, ctx)
    g = g * f
    _, g32 = energy_and_grad(energy, s, ctx)                                      # what the run computed
    g32 = g32.double() * f
    gn32 = torch.linalg.vector_norm(g32, dim=1)
    # s+ = s - eta g~: the step taken along g~ (lr x the clip factor, or what a line search accepted)
    eta = ((s - s_next) * g32).sum(1) / gn32.pow(2).clamp_min(1e-300)
    L = segment_lipschitz(e64, s, s - s_next, ctx, points=points, free=f.to(s.dtype), method=lipschitz)
    delta = relative_error(g32, g)
    gn = torch.linalg.vector_norm(g, dim=1)
    bound = 2 * (1 - delta) / (L * (1 + delta) ** 2)
    held = (delta < 1) & (eta < bound) & (gn > 0)
    promised = eta * ((1 - delta) - L * eta * (1 + delta) ** 2 / 2) * gn ** 2
    guaranteed = (e0 - e1) >= promised - rtol * (1 + e0.abs())
    etaL = eta * L
    return {"steps": int(len(s)), "every": int(every), "points": int(points), "lipschitz": lipschitz,
            "eta_L": _quantiles(etaL), "delta": _quantiles(delta), "L": _quantiles(L),
            "conditions_held": int(held.sum()), "guaranteed_decrease_when_held": int((held & guaranteed).sum()),
            "decreased_when_held": int((held & (e1 < e0)).sum()), "decreased": float((e1 < e0).double().mean()),
            "stable": bool(etaL.max() < 2.0) if len(etaL) else None,
            "clip_active": None if clip is None or not len(s) else float((gn32 > clip).double().mean())}


def term_alignment(learned: dict, analytic: dict, pairs: dict, states: torch.Tensor, context, free: torch.Tensor,
                   regions: dict) -> dict:
    """{pair: {region: {cosine, relative_error}}} for the gradients of learned term ``pairs[pair][0]`` against
    analytic term ``pairs[pair][1]`` on ``states`` (M, D), each region a (M,) mask; ``learned`` and ``analytic``
    map term names to energies."""
    grads = {}
    for name, energy in {**{f"learned.{k}": v for k, v in learned.items()},
                         **{f"analytic.{k}": v for k, v in analytic.items()}}.items():
        grads[name] = energy_and_grad(energy, states, context)[1].double() * free.to(states).double()
    out = {}
    for pair, (a, b) in pairs.items():
        ga, gb = grads[f"learned.{a}"], grads[f"analytic.{b}"]
        keep = torch.linalg.vector_norm(gb, dim=1) > 0
        out[pair] = {region: {"cosine": _quantiles(cosine(ga, gb)[m & keep]), "relative_error":
                              _quantiles(relative_error(ga, gb)[m & keep]), "states": int((m & keep).sum())}
                     for region, m in regions.items()}
    return out


PAIRS = {"constraint_vs_barrier": ("constraint", "constraint"), "quality_vs_tension": ("quality", "quality"),
         "total_vs_analytic": ("total", "total")}


def along_run(method, context, generator, *, steps: int, every: int, free: torch.Tensor, regions, analytic: dict,
              lipschitz: str = "auto") -> dict:
    """Along the run of a learned Settling ``method`` (every start of a multi-start one) on ``context``, recorded
    for ``steps`` steps without the stopping rule: Lemma 2 on the energy it descends, every ``every``-th step
    (``lemma``), and the learned energy's gradient against the analytic one's, term by term (``PAIRS``, those
    the learned energy has), on the regions ``regions(states, contexts)`` returns as {name: (M,) mask}
    (``by_term``). ``analytic`` maps the analytic energy's term names to energies; ``lipschitz``: as in
    ``descent_lemma``."""
    out = method.variant(steps=steps, stop_tol=None, record=True)(context, generator)
    stats = out.info["stats"]
    paths_ctx = out.info["settled"]["context"] if "settled" in out.info else out.info["context"]
    energy = method.settling.energy if hasattr(method, "settling") else method.energy
    lemma = descent_lemma(energy, stats.trajectory, paths_ctx, free=free, every=every, clip=method.cfg.clip,
                          lipschitz=lipschitz)
    kept = stats.trajectory[::every]
    states = kept.flatten(0, 1)                                             # (T' M, D) the recorded states
    rep = paths_ctx[torch.arange(kept.shape[1]).repeat(kept.shape[0])]
    masks = regions(states, rep)
    learned = method.constraint.terms()
    pairs = {p: ab for p, ab in PAIRS.items() if ab[0] in learned}
    return {"lemma": lemma, "by_term": term_alignment(learned, analytic, pairs, states, rep, free, masks),
            "steps": int(steps), "paths": int(kept.shape[1]), "regions": {r: int(m.sum()) for r, m in masks.items()}}
