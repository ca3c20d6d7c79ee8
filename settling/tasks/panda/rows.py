"""One row of the Panda experiment per method, by one selection rule for every method: its candidates (a
multi-start's settled starts, a sampler's draws, or its one output), each clamped to the joint limits; the strict pick
(its learned score alone) and the verified pick (the sphere model's verdict among the same candidates), both judged;
the rows per family; and the strict paths judged again at ``FINE_RESOLUTION``.
"""
from __future__ import annotations

import copy
import time
from typing import Optional

import torch

from settling.errors import ConfigError
from settling.harness import method_generator, run_methods, stream
from settling.methods.base import MethodOutput
from settling.methods.build import draws, trials
from settling.experiments.analysis import RULES
from settling.methods.multistart import MultiStartSettling, check_select, grades, pick_start
from settling.progress import progress
from settling.stats import wilson_interval
from settling.tasks.panda.problems import FAMILIES

FINE_RESOLUTION = 0.005


def per_family(task, per_ctx: dict, ctx) -> dict:
    """{family: the task's row on that family's problems}."""
    out = {}
    for f, fam in enumerate(FAMILIES):
        rows = torch.nonzero(per_ctx["family"] == f).flatten()
        if len(rows):
            sub = {k: v[rows] for k, v in per_ctx.items()}
            out[fam] = task.summarise(sub, ctx[rows])
    return out


def clamp_to_limits(task, ctx, states: torch.Tensor) -> torch.Tensor:
    """(M, D) states whose waypoints are clamped into the URDF's joint limits: the one clamp every method gets."""
    lower = torch.as_tensor(task.judge.lower, dtype=ctx.dtype)
    upper = torch.as_tensor(task.judge.upper, dtype=ctx.dtype)
    return ctx.state_of(torch.maximum(torch.minimum(ctx.path(states.to(ctx.dtype)), upper), lower))


def candidates(task, ctx, name: str, method, detail: dict, n: int, show: bool = False):
    """(B, N, D) the candidates of a method, clamped to the joint limits, and the scorer of its strict pick: a
    multi-start's settled starts and its own energy; a stochastic method's first draw and N - 1 more (each from its
    own stream) and None (the experiment's learned score); otherwise its one output (N = 1). ``show``: a bar over
    the draws."""
    info = detail["info"]
    if "all_paths" in info:                                          # multi-start: its starts, settled
        states, scorer = info["all_paths"], method.scorer
    elif method.stochastic and n > 1:
        states, scorer = draws_of(method, ctx, name, info["state"], n, show), None
    else:
        states, scorer = info["state"][:, None], None
    B, N, D = states.shape
    rep = ctx[torch.arange(B).repeat_interleave(N)]
    flat = states.reshape(B * N, D)
    ok = torch.isfinite(flat).all(1)
    flat = torch.where(ok[:, None], clamp_to_limits(task, rep, torch.nan_to_num(flat)), flat.to(ctx.dtype))
    return flat.reshape(B, N, D), scorer


def read_on_grid(scorer, substeps: Optional[int] = None, ends: Optional[int] = None, whose: str = "the scorer"):
    """``scorer`` read on another grid of the path, for a pick: ``substeps`` configurations a segment and ``ends``
    in the first and last (None: its own). A shallow copy, so the same weights, while the energy that settles keeps
    its own grid. A scorer with no such grid is refused (ConfigError)."""
    grid = {k: v for k, v in (("substeps", substeps), ("ends", ends)) if v is not None}
    if not grid:
        return scorer
    missing = [k for k in grid if not hasattr(scorer, k)]
    if missing:
        raise ConfigError(f"score_{missing[0]}: {whose} ({type(scorer).__name__}) reads no grid of configurations")
    other = copy.copy(scorer)
    for k, v in grid.items():
        setattr(other, k, int(v))
    return other


def learned_scores(scorer, states: torch.Tensor, ctx) -> dict:
    """(M,) each learned score of ``SCORES`` that ``scorer`` offers for states (M, D) in their contexts: its energy,
    and its largest single term where it has one (``max_term``); NaN read as inf."""
    out = {"energy": scorer(states, ctx)}
    if hasattr(scorer, "max_term"):
        out["max_term"] = scorer.max_term(states, ctx)
    return {k: torch.nan_to_num(v.to(ctx.dtype).cpu(), nan=float("inf")) for k, v in out.items()}


def scores_of(scorer, flat: torch.Tensor, ok: torch.Tensor, some) -> dict:
    """(M,) each learned score (``learned_scores``) of candidates flat (M, D): those ``ok`` (finite) scored in their
    contexts ``some``, the others inf."""
    out = {}
    for k, v in learned_scores(scorer, flat[ok], some).items():
        out[k] = torch.full((len(flat),), float("inf"), dtype=v.dtype)
        out[k][ok] = v
    return out


def rank(scores: dict, rule, free: Optional[torch.Tensor] = None) -> torch.Tensor:
    """(B,) the candidate that the scores (each (B, N)) of ``rule`` rank first (``pick_start``), among those of the
    best grade of ``free`` where given."""
    return pick_start(scores["energy"], free, [scores[n] for n in rule])


def select(task, ctx, states: torch.Tensor, scorer, verdict, rule=("energy",)) -> dict:
    """One selection rule for every method, on its N candidates (B, N, D): ``strict``, the candidate that the
    learned scores of ``rule`` rank first (``pick_start``: compared in turn, then by draw order), with no geometric
    test; ``verified``, the same ranking among the candidates the sphere model's ``verdict`` calls free (all of
    them where it calls none free); both judged, with the oracle (any candidate valid) and what each rule of
    ``RULES`` would have picked (``by_select``). N = 1: both are the one candidate."""
    B, N, D = states.shape
    rep = ctx[torch.arange(B).repeat_interleave(N)]
    flat = states.reshape(B * N, D)
    ok = torch.isfinite(flat).all(1)
    scores = {"energy": torch.full((B * N,), float("inf"), dtype=ctx.dtype)}
    grade = torch.full((B * N,), float("inf"), dtype=ctx.dtype)
    t0 = time.perf_counter()
    with torch.no_grad():
        if N > 1 and ok.any():
            some = rep[torch.nonzero(ok).flatten()]
            scores = scores_of(scorer, flat, ok, some)
            grade[ok] = grades(verdict(flat[ok], some).cpu()).to(ctx.dtype)
    score_s = time.perf_counter() - t0                  # the pick's cost (the judge's below is evaluation)
    scores, grade = {k: v.reshape(B, N) for k, v in scores.items()}, grade.reshape(B, N)
    if N > 1:
        check_select(rule, scorer)

    def ranked(free=None, names=rule):
        return rank(scores, names, free) if N > 1 else torch.zeros(B, dtype=torch.long)

    strict, verified = ranked(), ranked(grade)
    valid = torch.zeros(B * N, dtype=torch.bool)
    some = rep[torch.nonzero(ok).flatten()]
    judged = task.judge_paths(some.path(flat[ok]), some)
    valid[ok] = judged["valid"]
    valid = valid.reshape(B, N)
    rows = torch.arange(B)
    by_rule = {",".join(r): {"strict": int(valid[rows, ranked(names=r)].sum()),
                             "verified": int(valid[rows, ranked(grade, r)].sum())}
               for r in RULES if N > 1 and all(n in scores for n in r)}
    return {"strict": strict, "verified": verified, "valid": valid, "grade": grade, "pick": states[rows, strict],
            "success_strict": valid[rows, strict], "success_verified": valid[rows, verified],
            "oracle": valid.any(1), "verdict_free": torch.isfinite(grade) & (grade == 0), "score_s": score_s,
            "by_select": by_rule}


def fine_rejudge(task, ctx, paths: torch.Tensor, valid: torch.Tensor, diverged: Optional[torch.Tensor] = None) -> dict:
    """The same paths judged again at ``FINE_RESOLUTION`` rad between checked configurations (the judge's default
    is 0.02): how many pass, and how many verdicts change, each way (the two grids share few configurations, so a
    change either way is possible)."""
    fine = task.judge_paths(paths, ctx, resolution=FINE_RESOLUTION)["valid"]
    if diverged is not None:
        fine = fine & ~diverged.cpu()
    valid = valid.bool().cpu()
    return {"resolution": FINE_RESOLUTION, "valid": int(fine.sum()), "valid_to_invalid": int((valid & ~fine).sum()),
            "invalid_to_valid": int((~valid & fine).sum())}


def evaluate_method(task, ctx, name: str, method, cfg, comps, verdict) -> tuple[dict, dict, torch.Tensor, dict]:
    """One method's row: its ``cfg.candidates`` candidates (``candidates``), the one selection rule (``select``):
    ``success`` strict, ``success_verified``; for a sampler its single draw's success as well (``single``). Then its
    rows per family, its strict paths (B, W, 7) and what its paths file keeps beside them: the judge's verdict on
    each strict path, and where it picks among N > 1 every candidate's state (B, N, D), verdict (B, N) and sphere-
    model grade (B, N), so that another learned rule can pick again without settling (``experiment=panda_select``)."""
    rows, raw = run_methods(task, {name: method}, ctx, generator=lambda n: method_generator(n))
    own, detail = rows[name], raw[name]
    t0 = time.perf_counter()
    n = draws(cfg.methods[name], cfg.candidates)
    cands, scorer = candidates(task, ctx, name, method, detail, n, show=cfg.progress)
    if scorer is None and cands.shape[1] > 1:                 # a sampler's best-of-N: by the experiment's learned score
        scorer = read_on_grid(comps.trained[cfg.score_model], cfg.score_substeps, cfg.score_ends)
    drawn_s = time.perf_counter() - t0
    sel = select(task, ctx, cands, scorer, verdict, cfg.select)
    pick = sel["pick"]
    out = MethodOutput(torch.nan_to_num(pick), ~torch.isfinite(pick).all(1))
    per_ctx = task.score(out, ctx)
    row = task.summarise(per_ctx, ctx)
    k, B = int(sel["success_verified"].sum()), len(ctx)
    seconds = detail["seconds"] + drawn_s + sel["score_s"]
    row.update({
        "success_verified": k / B, "verified": {"valid": k, "wilson95": list(wilson_interval(k, B))},
        "candidates": int(cands.shape[1]), "any_of_n": float(sel["oracle"].double().mean()),
        "verdict_free": float(sel["verdict_free"].any(1).double().mean()) if cands.shape[1] > 1 else None,
        "seconds_per_problem": seconds / B,
        "net_evals_per_context": own["net_evals_per_context"] * (1 if "all_paths" in detail["info"] else cands.shape[1]),
        "grad_evals_per_context": own["grad_evals_per_context"] * (1 if "all_paths" in detail["info"] else cands.shape[1]),
        "timing": {"wall_s": seconds, "wall_ms_per_context": 1e3 * seconds / B, "method_s": detail["seconds"],
                   "more_draws_s": drawn_s, "score_s": sel["score_s"]},
        "trials": trials(cfg.methods[name]), "select": list(cfg.select), "by_select": sel["by_select"]})
    saved = {"valid": per_ctx["valid"]}
    if cands.shape[1] > 1:
        saved.update(candidate_states=cands.double(), candidate_valid=sel["valid"], candidate_grade=sel["grade"])
    row["fine_judge"] = fine_rejudge(task, ctx, ctx.path(out.paths.to(ctx.dtype)), per_ctx["valid"], out.diverged)
    if method.stochastic and "all_paths" not in detail["info"]:
        row["single"] = {"success": own["success"], "valid": own["valid"], "wilson95": own["wilson95"]}
    fam = per_family(task, per_ctx, ctx)
    for f, r in fam.items():
        rows_f = ctx.family == FAMILIES.index(f)
        r["success_verified"] = float(sel["success_verified"][rows_f].double().mean())
        r["any_of_n"] = float(sel["oracle"][rows_f].double().mean())
    return row, fam, ctx.path(out.paths.to(ctx.dtype)).double(), saved


def best_of_n(method, spec: dict, n: int) -> bool:
    """Whether ``method`` picks among several draws of its own by the experiment's learned score (a stochastic
    method that is not a multi-start, drawn more than once)."""
    return method.stochastic and not isinstance(method, MultiStartSettling) and draws(spec, n) > 1


def draws_of(method, ctx, name: str, first: torch.Tensor, n: int, show: bool = False) -> torch.Tensor:
    """(B, n, D): the first draw's states and n - 1 more, each from its own stream (``show``: a bar over them)."""
    more = [method(ctx, method_generator(stream(name, method), draw=d)).info["state"]
            for d in progress(range(1, n), desc=f"{name}: draws 2-{n}", disable=not show)]
    return torch.stack([first, *more], 1)
