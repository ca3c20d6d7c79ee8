"""The phases after the result rows that every trained-model experiment shares, written once for any task.

    out = sensitivity(task, methods, ctx, sigmas, generator)      # success against the tie-break sigma
    out = compute_sweep(task, methods, ctx, sweep, generator)      # success against each method's compute knob
    out = success_vs_steps(task, methods, ctx, steps, generator)   # success against settling steps, then converged
    out = alignment(task, methods, ctx, generator, ...)            # Lemma 2 and the critic against the analytic energy
    fns = per_k_phases(task, methods, cfg, contexts, sweep_contexts)   # all four at one K, bound to the contexts

Each returns ``{method: rows}``; a row is the sweep's point plus ``task.sweep_point(per_context)``, whose
``success`` is the share of valid outputs in every task. ``generator(name)`` is the method's stream (``streams``).
The task supplies what is its own through its methods: ``sweep_point``, ``analytic_terms`` and ``alignment_regions``.
``run_phases`` runs the ones a config's ``phases`` lists, in its order, and times each.
"""
from __future__ import annotations

import time
from typing import Callable

import torch

from settling.alignment.terms import along_run
from settling.harness import cost, method_generator, stream
from settling.logs import get_logger
from settling.methods.base import MethodOutput, nonfinite_rows
from settling.methods.multistart import MultiStartSettling
from settling.methods.settling import Settling, is_learned

log = get_logger(__name__)

PHASES = ("sensitivity", "compute_sweep", "success_vs_steps", "alignment")   # what may run after the result rows


def learned_settlers(methods: dict) -> dict:
    """The Settling methods (single- and multi-start) that descend a learned constraint for at least one step:
    the ones whose delta and step size are measured."""
    return {n: m for n, m in methods.items() if isinstance(m, (Settling, MultiStartSettling))
            and is_learned(m.constraint) and m.cfg.steps > 0}


def sensitivity(task, methods: dict, ctx, sigmas, generator: Callable) -> dict:
    """Every single-start Settling that has an energy, at each tie-break sigma of ``sigmas``."""
    return {name: [{"sigma": s, **task.sweep_point(task.score(m.variant(sigma=s)(ctx, generator(name)), ctx))}
                   for s in sigmas]
            for name, m in methods.items() if isinstance(m, Settling) and m.energy is not None}


def compute_sweep(task, methods: dict, ctx, sweep, generator: Callable) -> dict:
    """Each method over the compute it has a knob for (``Method.compute_curve``: steps, starts, denoising
    steps), ordered by its evaluations per context (network + gradient)."""
    out = {}
    for name, method in methods.items():
        rows = []
        for point, variant in method.compute_curve(sweep):
            t0 = time.perf_counter()
            o = variant(ctx, generator(name))
            sec = time.perf_counter() - t0
            rows.append({**point, **cost(o, sec, len(ctx)), **task.sweep_point(task.score(o, ctx))})
        if rows:
            out[name] = sorted(rows, key=lambda r: r["net_evals_per_context"] + r["grad_evals_per_context"])
            log.info("compute sweep, %s: %d points (%.0f s)", name, len(rows), sum(r["timing"]["wall_s"] for r in rows))
    return out


def success_along_run(task, method, ctx, generator, steps: list[int]) -> list[dict]:
    """Success at each number of settling steps of ``steps``, read off one run of ``method`` (a Settling or a
    multi-start Settling) to the largest of them without its stopping rule: the state after n steps of a longer
    run is the state of an n-step run, and a multi-start method picks, at each point, the start its ``select``
    ranks first there (the lowest energy by default). Then the method as it is configured (its stopping rule:
    'converged'), from the same draws: ``generator`` is rewound to its state at the call, so every point settles
    the same starts."""
    start = None if generator is None else generator.get_state()
    run = method.variant(steps=max(steps), stop_tol=None, record=True)
    stats = run(ctx, generator).info["stats"]
    B, M = len(ctx), stats.energy.shape[0]
    N = M // B                                                          # starts per context (1: single start)
    rows = []
    for n in sorted(steps):
        state, energy = stats.trajectory[n], stats.energy[:, n].clone()  # (M, D), (M,)
        energy[nonfinite_rows(state) | ~torch.isfinite(energy)] = float("inf")
        if isinstance(method, MultiStartSettling):
            pick = torch.arange(B) * N + method.pick(state, ctx[torch.arange(B).repeat_interleave(N)], energy)
        else:
            pick = torch.arange(B) * N + energy.reshape(B, N).argmin(1)
        paths = method.space.decode(state[pick])
        rows.append({"steps": n, **task.sweep_point(task.score(MethodOutput(paths, nonfinite_rows(paths)), ctx))})
    if generator is not None:
        generator.set_state(start)
    conv = method(ctx, generator)
    used = conv.info["stats"].steps_used
    rows.append({"steps": "converged",
                 **({} if used is None else {"steps_used": {"p50": float(used.double().median()), "max": int(used.max())}}),
                 **task.sweep_point(task.score(conv, ctx))})
    return rows


def success_vs_steps(task, methods: dict, ctx, steps: list[int], generator: Callable) -> dict:
    """``success_along_run`` for every learned Settling method that has a stopping rule."""
    return {name: success_along_run(task, m, ctx, generator(name), list(steps))
            for name, m in learned_settlers(methods).items() if m.cfg.stop_tol is not None}


def alignment(task, methods: dict, ctx, generator: Callable, *, steps: int | None = None, every: int | None = None,
              starts: int | None = None, paths: int | None = None, lipschitz: str = "auto") -> dict:
    """Along every learned Settling run on ``ctx``, over its operator's steps (at most ``steps``) with the stopping
    rule off (``alignment.terms.along_run``): Lemma 2 on the energy it descends, every ``every``-th step (None: a
    hundredth of the steps), and the learned energy's gradient against the task's analytic one, term by term, on
    the regions of ``task.alignment_regions``. A multi-start run reads its first ``starts`` starts (None: all);
    ``paths`` caps contexts x starts (None: every context of ``ctx``)."""
    free = task.space.interior().double()
    out = {}
    for name, m in learned_settlers(methods).items():
        if starts is not None and isinstance(m, MultiStartSettling):
            m = m.variant(starts=min(m.starts, starts))
        c = ctx
        if paths is not None:
            per_context = getattr(m, "starts", 1)
            c = ctx[torch.arange(min(max(1, -(-paths // per_context)), len(ctx)))]
        n = m.cfg.steps if steps is None else min(m.cfg.steps, steps)
        out[name] = along_run(m, c, generator(name), steps=n, every=every or max(1, n // 100), free=free,
                              regions=task.alignment_regions, analytic=task.analytic_terms(), lipschitz=lipschitz)
    return out


def streams(methods: dict, **where) -> Callable:
    """name -> the generator of method ``name``'s stream (``harness.stream``) at ``where`` (k, draw)."""
    return lambda name: method_generator(stream(name, methods.get(name)), **where)


def per_k_phases(task, methods: dict, cfg, contexts: Callable, sweep_contexts: Callable) -> dict:
    """The four phases of an experiment with one K of interest (``cfg.sensitivity_k``): the sensitivity and the
    alignment on ``contexts()``, the compute and steps sweeps on ``sweep_contexts()`` (each built when its phase
    runs), every method on its stream at that K (``streams``). ``cfg`` has sigmas, compute_sweep, steps_sweep,
    alignment_steps and alignment_contexts."""
    gen = streams(methods, k=cfg.sensitivity_k)
    return {
        "sensitivity": lambda: sensitivity(task, methods, contexts(), cfg.sigmas, gen),
        "compute_sweep": lambda: compute_sweep(task, methods, sweep_contexts(), cfg.compute_sweep, gen),
        "success_vs_steps": lambda: success_vs_steps(task, methods, sweep_contexts(), cfg.steps_sweep, gen),
        "alignment": lambda: alignment(task, methods, contexts(), gen, steps=cfg.alignment_steps,
                                       paths=cfg.alignment_contexts)}


def run_phases(metrics: dict, timing: dict, phases: list[str], fns: dict) -> None:
    """Run ``fns[key]()`` for each key of ``phases`` (in that order) into ``metrics[key]``, timed into
    ``timing[key + '_s']``; a phase ``fns`` offers that ``phases`` does not list is recorded as ``{}``."""
    for key in phases:
        log.info("%s ...", key)
        t0 = time.perf_counter()
        metrics[key] = fns[key]()
        timing[f"{key}_s"] = time.perf_counter() - t0
        log.info("%s done (%.0f s)", key, timing[f"{key}_s"])
    for key in fns:
        if key not in phases:
            metrics[key] = {}
            log.info("%s not run (phases: %s)", key, list(phases))
