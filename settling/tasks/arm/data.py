"""The planar arm's data: the planner that makes demonstrations, the training and evaluation sets, the critic's pairs.

The planner settles the analytic energy (``energy.ArmEnergy``) from ``starts`` initialisations per context, each a
detour through a random via configuration at the middle waypoint, its base, elbow and wrist on the side of one of
the 8 mode codes (``core.mode_code``) in turn; it keeps, per mode code, the shortest result the judge passes. So a
context's demonstrations are its distinct modes, and the mean of two of them is the collapse the paper names.

Training contexts come from the training stream (``settling.tasks.base.training_rng``) with K uniform over
``train_ks``; a context the planner finds no valid path for is kept out of training (its count is recorded).
Evaluation sets carry their planner paths as the reference. Both are cached under ``task.data.cache_dir``,
named by a hash of everything that decides their contents.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import List
from pathlib import Path

import numpy as np
import torch

from settling.cache import cached, spec_digest
from settling.errors import require
from settling.methods.settling import Settling
from settling.operator import OperatorConfig
from settling.progress import progress as progress_bar
from settling.states import Euclidean
from settling.tasks.arm.core import ArmContext, ArmGeometry, draw_contexts, judge, make_contexts, mode_code
from settling.tasks.arm.energy import ArmEnergy, EnergyConfig
from settling.tasks.base import CriticPairs, Demonstrations, training_rng

FORMAT_VERSION = 1
PLANNER_SPAWN_KEY = 0xA2F1    # the planner's via configurations, apart from the contexts' streams


def _planner_operator() -> OperatorConfig:
    return OperatorConfig(steps=300, lr=0.05, sigma=0.0, clip=None, lam_anchor=0.0, stop_tol=1e-3, check_every=25,
                          line_search=True, stop_on_stall=True)


@dataclass
class PlannerConfig:
    operator: OperatorConfig = field(default_factory=_planner_operator)
    starts: int = 16              # initialisations per context (the 8 mode codes in turn)
    via: float = 1.2              # the via configuration's largest offset per joint (rad)
    chunk: int = 2048             # paths settled per batch

    def __post_init__(self):
        require(self.starts >= 1, "starts", ">= 1", self.starts)
        require(self.via > 0, "via", "> 0", self.via)
        require(self.chunk >= 1, "chunk", ">= 1", self.chunk)


@dataclass
class DataConfig:
    seed: int = 0                 # the training stream
    contexts: int = 600           # training contexts planned (those with no valid plan are left out)
    heldout: int = 100            # held-out contexts from the same stream
    cache_dir: str = "data/cache"   # where training and evaluation sets are cached

    def __post_init__(self):
        require(self.seed >= 0, "seed", ">= 0", self.seed)
        require(self.contexts >= 1, "contexts", ">= 1", self.contexts)
        require(self.heldout >= 1, "heldout", ">= 1", self.heldout)


def initialisations(ctx: ArmContext, p: PlannerConfig, rng: np.random.Generator) -> torch.Tensor:
    """(B, starts, D): detours through a via configuration at the middle waypoint (a sine bump in each joint)."""
    B, S, W = len(ctx), p.starts, ctx.waypoints
    code = np.arange(S) % 8
    sign = np.stack([np.where(code >> b & 1, 1.0, -1.0) for b in range(3)], -1)           # (S, 3)
    mid = ctx.straight()[:, W // 2].numpy()                                                 # (B, 3)
    target = np.concatenate((mid[:, None, :1] + sign[None, :, :1] * rng.uniform(0.2, p.via, (B, S, 1)),
                             sign[None, :, 1:] * rng.uniform(0.2, p.via + 0.8, (B, S, 2))), -1)
    bump = np.sin(np.linspace(0, np.pi, W)[1:-1])                                           # (W - 2,)
    offset = torch.as_tensor(target - mid[:, None], dtype=ctx.start.dtype)                  # (B, S, 3)
    return (offset[:, :, None, :] * torch.as_tensor(bump, dtype=ctx.start.dtype)[:, None]).flatten(2)


def plan(ctx: ArmContext, g: ArmGeometry, e: EnergyConfig, p: PlannerConfig, rng, *, progress: bool = False) -> dict:
    """Settle ``p.starts`` initialisations per context; per mode code, keep the shortest valid result. Returns
    {'states' (M, D), 'context' (M,), 'code' (M,), 'length' (M,), 'n_demos' (B,), 'shortest' (B,) (inf: none)}."""
    B, S = len(ctx), p.starts
    init = initialisations(ctx, p, rng)
    flat, rep = init.flatten(0, 1), ctx[torch.arange(B).repeat_interleave(S)]
    settler = Settling(Euclidean(flat.shape[1]), None, ArmEnergy(g, e), p.operator)    # every operator key applies
    out = []
    bar = progress_bar(total=len(flat), desc="arm: planning", disable=not progress)
    for i in range(0, len(flat), p.chunk):
        s = settler.relax(flat[i: i + p.chunk], rep[torch.arange(i, min(i + p.chunk, len(flat)))]).info["state"]
        out.append(s)
        bar.update(len(s))
    bar.close()
    states = torch.cat(out)
    paths = rep.path(states)
    valid, code = judge(paths, rep, g)["valid"], mode_code(paths, rep)
    length = torch.diff(paths, dim=1).norm(dim=-1).sum(1)
    keep = []
    for b in range(B):
        best = {}
        for j in range(b * S, (b + 1) * S):
            c = int(code[j])
            if bool(valid[j]) and (c not in best or length[j] < length[best[c]]):
                best[c] = j
        keep += [best[c] for c in sorted(best)]
    keep = torch.tensor(keep, dtype=torch.int64)
    context = keep // S
    n = torch.bincount(context, minlength=B)
    shortest = torch.full((B,), float("inf"), dtype=torch.float64)
    shortest.scatter_reduce_(0, context, length[keep].double(), "amin")
    return {"states": states[keep].float(), "context": context, "code": code[keep], "length": length[keep].double(),
            "n_demos": n, "shortest": shortest}


def _spec(t) -> dict:
    geometry = {k: v for k, v in asdict(t).items() if k in ArmGeometry.__dataclass_fields__}
    return {"geometry": geometry, "energy": asdict(t.energy), "planner": asdict(t.planner)}


def _cached(spec: dict, cache_dir: str, kind: str, build):
    full = {"kind": kind, "format_version": FORMAT_VERSION, **spec}
    digest = spec_digest(full)
    path = Path(cache_dir) / f"arm-{kind}-{digest}.pt"
    return cached(path, full, build, key="task.data.cache_dir"), path


def tensors(ctx: ArmContext) -> dict:
    return {k: getattr(ctx, k) for k in ("seeds", "start", "goal", "centres", "radii", "mask")}


def context_from(d: dict, waypoints: int) -> ArmContext:
    return ArmContext(**d, waypoints=waypoints)


def training_set(t, *, progress: bool = True) -> tuple[dict, Path]:
    """``data.contexts + data.heldout`` training contexts (K uniform over ``train_ks``) and their plans."""
    d = t.data
    spec = {**_spec(t), "ks": list(t.train_ks), "seed": d.seed, "n": d.contexts, "heldout": d.heldout}

    def build():
        rng = training_rng(d.seed)
        n = d.contexts + d.heldout
        ks = rng.choice(np.asarray(list(t.train_ks)), n)
        ctx = draw_contexts(rng.spawn(n), ks.tolist(), (-(1 + np.arange(n))).tolist(), t)
        plans = plan(ctx, t, t.energy, t.planner, np.random.default_rng(np.random.SeedSequence(
            d.seed, spawn_key=(PLANNER_SPAWN_KEY,))), progress=progress)
        return {"contexts": tensors(ctx), "plans": plans, "n_train": d.contexts}

    return _cached(spec, d.cache_dir, "train", build)


def evaluation_set(t, k: int, seeds: list, *, progress: bool = True) -> tuple[ArmContext, dict]:
    """The evaluation contexts ``seeds`` with K = k discs, and the planner's paths for them (the reference)."""
    spec = {**_spec(t), "k": k, "seeds": [seeds[0], len(seeds)]}

    def build():
        ctx = make_contexts(seeds, k, t)
        rng = np.random.default_rng(np.random.SeedSequence(seeds[0], spawn_key=(PLANNER_SPAWN_KEY, k)))
        return {"contexts": tensors(ctx), "plans": plan(ctx, t, t.energy, t.planner, rng, progress=progress)}

    data, _ = _cached(spec, t.data.cache_dir, "eval", build)
    return context_from(data["contexts"], t.waypoints), data["plans"]


def split(data: dict, which: str, waypoints: int) -> tuple[ArmContext, dict]:
    """The training ('train') or held-out contexts that have a plan, and their plans re-indexed to them."""
    n_train, plans = data["n_train"], data["plans"]
    ctx = context_from(data["contexts"], waypoints)
    lo, hi = (0, n_train) if which == "train" else (n_train, len(ctx))
    rows = [i for i in range(lo, hi) if int(plans["n_demos"][i]) > 0]
    local = torch.full((len(ctx),), -1, dtype=torch.int64)
    local[rows] = torch.arange(len(rows))
    keep = local[plans["context"]] >= 0
    return ctx[torch.tensor(rows, dtype=torch.int64)], {
        "states": plans["states"][keep], "context": local[plans["context"][keep]], "code": plans["code"][keep],
        "length": plans["length"][keep]}


def demonstrations(ctx: ArmContext, plans: dict) -> Demonstrations:
    return Demonstrations(ctx, plans["states"], plans["context"], length=plans["length"].float(), code=plans["code"])


@dataclass
class PairsConfig:
    """The critic's pairs: a context's demonstrations are its positives; its negatives are candidates the judge
    rejects: the straight line, means of two of its demonstrations (the conditional mean), noisy demonstrations."""

    positives_per_context: int = 4   # positives kept per context (its demonstrations, drawn with replacement)
    negatives_per_context: int = 8   # negatives kept per context (candidates the judge rejects)
    noise_scales: List[float] = field(default_factory=lambda: [0.1, 0.3, 0.6])   # std of the noisy candidates (rad)
    pos_noise: float = 0.01          # std of the noise on a positive that keeps it valid (else it is kept as is)

    def __post_init__(self):
        require(self.positives_per_context >= 1, "positives_per_context", ">= 1", self.positives_per_context)
        require(self.negatives_per_context >= 1, "negatives_per_context", ">= 1", self.negatives_per_context)
        require(all(s > 0 for s in self.noise_scales), "noise_scales", "a list of values > 0", list(self.noise_scales))


def critic_pairs(ctx: ArmContext, plans: dict, g: ArmGeometry, p: PairsConfig, rng: np.random.Generator) -> CriticPairs:
    C, D = len(ctx), plans["states"].shape[1]
    P, Q = p.positives_per_context, p.negatives_per_context
    states, owner = plans["states"].double(), plans["context"]
    pos = torch.zeros(C, P, D, dtype=torch.float64)
    cand = []                                                            # (C, n, D) candidates per kind
    for c in range(C):
        mine = states[owner == c]
        pos[c] = mine[torch.as_tensor(rng.integers(0, len(mine), P))]
    noisy = pos + torch.as_tensor(rng.normal(0, p.pos_noise, pos.shape))
    ok = judge(ctx[torch.arange(C).repeat_interleave(P)].path(noisy.flatten(0, 1)),
               ctx[torch.arange(C).repeat_interleave(P)], g)["valid"].reshape(C, P)
    pos = torch.where(ok[..., None], noisy, pos)
    cand.append(torch.zeros(C, 1, D, dtype=torch.float64))                                 # the straight line
    j = torch.as_tensor(rng.integers(0, P, (C, 2 * Q, 2)))
    pick = lambda k: torch.gather(pos, 1, j[..., k, None].expand(C, 2 * Q, D))           # noqa: E731
    cand.append(0.5 * (pick(0) + pick(1)))                                                # means of two positives
    for s in p.noise_scales:
        cand.append(pick(0) + torch.as_tensor(rng.normal(0, s, (C, 2 * Q, D))))
    cand = torch.cat(cand, 1)
    n = cand.shape[1]
    rep = ctx[torch.arange(C).repeat_interleave(n)]
    bad = ~judge(rep.path(cand.flatten(0, 1)), rep, g)["valid"].reshape(C, n)            # the straight line: always
    neg = torch.zeros(C, Q, D, dtype=torch.float64)
    for c in range(C):
        idx = torch.nonzero(bad[c]).flatten()
        neg[c] = cand[c, idx[torch.as_tensor(rng.integers(0, len(idx), Q))]]
    return CriticPairs(ctx.features(), pos, neg, ctx, info={"negatives_bad": float(bad.double().mean())})
