"""Slalom demonstrations: the multimodal training set, and the reference set of each evaluation context.

Training contexts come from the training stream (``settling.data.training_rng``, a spawn key), with
K drawn uniformly from ``train_ks`` per context; evaluation contexts are ``default_rng(seed)``, for
any K of ``ks`` (which may exceed every training K). The reference set of an evaluation context
settles the ``reference_classes`` shortest classes (``PlannerConfig.max_classes`` for training). Both are
planned by ``settling.tasks.slalom.plan_demonstrations`` and cached under ``data/cache`` (the
file name is a hash of everything that determines the contents). See ``data/README.md``.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from settling.cache import cached
from settling.data import training_rng
from settling.tasks.slalom import (
    PlannerConfig,
    SlalomContext,
    make_slalom_contexts,
    plan_demonstrations,
    sample_contexts,
)

FORMAT_VERSION = 2


def _plain(cfg) -> dict:
    if hasattr(cfg, "__dataclass_fields__"):
        from dataclasses import asdict
        return asdict(cfg)
    return OmegaConf.to_container(cfg, resolve=True)


def _cached(spec: dict, cache_dir: str, kind: str, build):
    """(data, path): ``settling.cache.cached`` under ``slalom-{kind}-<hash of spec>.pt``; a damaged or
    mismatched file is named in a warning and rebuilt."""
    full = {"kind": kind, "format_version": FORMAT_VERSION, **spec}
    digest = hashlib.sha256(json.dumps({"kind": kind, "v": FORMAT_VERSION, **spec}, sort_keys=True).encode()).hexdigest()[:16]
    path = Path(cache_dir) / f"slalom-{kind}-{digest}.pt"
    return cached(path, full, build, key="slalom.cache_dir"), path


def context_tensors(ctx: SlalomContext) -> dict:
    return {"centres": ctx.centres, "radii": ctx.radii, "mask": ctx.mask, "seeds": ctx.seeds}


def context_from(d: dict) -> SlalomContext:
    return SlalomContext(d["centres"], d["radii"], d["mask"], d["seeds"])


def training_set(s, *, progress: bool = True) -> tuple[dict, Path]:
    """``n_train`` contexts (K uniform over ``train_ks``) plus ``n_heldout`` more, with their demonstrations."""
    spec = {"task": _plain(s.task), "planner": _plain(s.planner), "ks": list(s.train_ks), "seed": s.train_seed,
            "n": s.train_contexts, "heldout": s.heldout_contexts}

    def build():
        rng = training_rng(s.train_seed)
        n = s.train_contexts + s.heldout_contexts
        ks = rng.choice(np.asarray(list(s.train_ks)), n)
        # One child generator per context, so a context does not depend on how many tries the others took.
        children = rng.spawn(n)
        ctx = sample_contexts(children, ks.tolist(), -(1 + np.arange(n)), s.task)
        demos = plan_demonstrations(ctx, s.task, s.planner, progress=progress and s.progress)
        return {"contexts": context_tensors(ctx), "demos": demos, "n_train": s.train_contexts}

    return _cached(spec, s.cache_dir, "train", build)


def evaluation_set(s, k: int, *, progress: bool = True) -> tuple[SlalomContext, dict]:
    """The evaluation contexts for K = k (seeds ``eval_first_seed + k * eval_seed_stride + i``, i < eval_n,
    or < min(eval_n, eval_n_crowded) for a crowded K), and
    their reference demonstrations (for the shortest valid path; never used in training)."""
    n = s.eval_n if k < s.task.crowded_from or s.eval_n_crowded is None else min(s.eval_n, s.eval_n_crowded)
    seeds = list(range(s.eval_first_seed + k * s.eval_seed_stride, s.eval_first_seed + k * s.eval_seed_stride + n))
    planner = PlannerConfig(**{**_plain(s.planner), "max_classes": int(s.reference_classes)})
    spec = {"task": _plain(s.task), "planner": _plain(planner), "k": k, "seeds": [seeds[0], len(seeds)]}

    def build():
        ctx = make_slalom_contexts(seeds, k, s.task)
        return {"contexts": context_tensors(ctx), "demos": plan_demonstrations(ctx, s.task, planner, progress=progress and s.progress)}

    data, _ = _cached(spec, s.cache_dir, "eval", build)
    return context_from(data["contexts"]), data["demos"]
