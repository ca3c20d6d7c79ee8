"""Slalom demonstrations: the multimodal training set, and the reference set of each evaluation context.

Training contexts come from the training stream (``settling.tasks.base.training_rng``, a spawn key),
with K drawn uniformly from ``train_ks`` per context; evaluation contexts are ``default_rng(seed)``, for any K
(which may exceed every training K). The reference set of an evaluation context settles the
``reference_classes`` shortest classes (``planner.max_classes`` for training). Both are planned by
``settling.tasks.slalom.planner.plan_demonstrations`` and cached under ``task.data.cache_dir`` (the file
name is a hash of everything that determines the contents). See ``data/README.md``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch

from settling.cache import cached, spec_digest
from settling.errors import require
from settling.tasks.base import Demonstrations, training_rng
from settling.tasks.slalom.core import SlalomContext, SlalomGeometry, make_slalom_contexts, sample_contexts
from settling.tasks.slalom.planner import plan_demonstrations

FORMAT_VERSION = 3


@dataclass
class DataConfig:
    """The slalom training set."""

    seed: int = 0                  # the training stream (contexts, their K, the critic's pairs)
    contexts: int = 3000           # training contexts, K uniform over task.train_ks
    heldout: int = 200             # held-out contexts from the same stream (the models' held-out scores)
    cache_dir: str = "data/cache"  # where training and evaluation sets are cached
    crowded: float = 0.0           # share of training contexts drawn with the crowded geometry (K stays in train_ks)

    def __post_init__(self):
        require(self.seed >= 0, "seed", ">= 0", self.seed)
        require(self.contexts >= 1, "contexts", ">= 1", self.contexts)
        require(self.heldout >= 1, "heldout", ">= 1", self.heldout)
        require(0 <= self.crowded <= 1, "crowded", "in [0, 1]", self.crowded)


def geometry_record(t) -> dict:
    """The geometry fields of the task's config (what a layout depends on)."""
    return {f.name: getattr(t, f.name) for f in fields(SlalomGeometry)}


def _cached(spec: dict, cache_dir: str, kind: str, build):
    """(data, path): ``settling.cache.cached`` under ``slalom-{kind}-<hash of spec>.pt``; a damaged or
    mismatched file is named in a warning and rebuilt."""
    full = {"kind": kind, "format_version": FORMAT_VERSION, **spec}
    digest = spec_digest(full)
    path = Path(cache_dir) / f"slalom-{kind}-{digest}.pt"
    return cached(path, full, build, key="task.data.cache_dir"), path


def context_tensors(ctx: SlalomContext) -> dict:
    return {"centres": ctx.centres, "radii": ctx.radii, "mask": ctx.mask, "seeds": ctx.seeds}


def context_from(d: dict) -> SlalomContext:
    return SlalomContext(d["centres"], d["radii"], d["mask"], d["seeds"])


def training_set(t, *, progress: bool = True) -> tuple[dict, Path]:
    """``data.contexts`` contexts (K uniform over ``train_ks``) plus ``data.heldout`` more, with their
    demonstrations."""
    d = t.data
    spec = {"geometry": geometry_record(t), "energy": asdict(t.energy), "planner": asdict(t.planner),
            "ks": list(t.train_ks), "seed": d.seed, "n": d.contexts, "heldout": d.heldout,
            **({"crowded": d.crowded} if d.crowded else {})}

    def build():
        rng = training_rng(d.seed)
        n = d.contexts + d.heldout
        ks = rng.choice(np.asarray(list(t.train_ks)), n)
        crowded = rng.random(n) < d.crowded if d.crowded else None      # drawn only when asked for: streams unchanged
        # One child generator per context, so a context does not depend on how many tries the others took.
        children = rng.spawn(n)
        ctx = sample_contexts(children, ks.tolist(), -(1 + np.arange(n)), t, crowded=crowded)
        demos = plan_demonstrations(ctx, t, t.energy, t.planner, progress=progress)
        return {"contexts": context_tensors(ctx), "demos": demos, "n_train": d.contexts}

    return _cached(spec, d.cache_dir, "train", build)


def evaluation_set(t, k: int, seeds: list, *, progress: bool = True) -> tuple[SlalomContext, dict]:
    """The evaluation contexts ``seeds`` with K = k obstacles, carrying their shortest reference
    demonstration (``reference_length``), and those demonstrations (never used in training)."""
    planner = replace(t.planner, max_classes=int(t.reference_classes))
    spec = {"geometry": geometry_record(t), "energy": asdict(t.energy), "planner": asdict(planner), "k": k,
            "seeds": [seeds[0], len(seeds)]}

    def build():
        ctx = make_slalom_contexts(seeds, k, t)
        return {"contexts": context_tensors(ctx), "demos": plan_demonstrations(ctx, t, t.energy, planner,
                                                                               progress=progress)}

    data, _ = _cached(spec, t.data.cache_dir, "eval", build)
    return replace(context_from(data["contexts"]), reference_length=data["demos"]["shortest"]), data["demos"]


class Split:
    """Demonstrations of a set of contexts: features per context, demos with their context index."""

    def __init__(self, data: dict, which: str):
        n_train = data["n_train"]
        ctx_all = context_from(data["contexts"])
        d = data["demos"]
        lo, hi = (0, n_train) if which == "train" else (n_train, len(ctx_all))
        keep = (d["context"] >= lo) & (d["context"] < hi)
        self.ctx = ctx_all[torch.arange(lo, hi)]
        self.feats = self.ctx.features().float()
        self.states = d["states"][keep]
        self.ci = d["context"][keep] - lo
        self.code = d["code"][keep]
        self.length = d["length"][keep]
        self.shortest = d["shortest"][lo:hi]

    def __len__(self):
        return len(self.states)

    def demonstrations(self) -> Demonstrations:
        return Demonstrations(self.ctx, self.states, self.ci, length=self.length, code=self.code)
