"""The slalom task for the harness: ``SlalomTask`` and its config.

The task family and its geometry are ``settling.tasks.slalom.core``; the analytic energy and the
planner that makes the demonstrations ``settling.tasks.slalom.planner``; the training and evaluation
sets ``settling.tasks.slalom.data``; the critic's pairs ``settling.tasks.slalom.pairs``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import List

import numpy as np
import torch

from settling.errors import require
from settling.operator import operator_record
from settling.stats import quantiles, wilson_interval
from settling.tasks import paths
from settling.tasks.base import Task
from settling.tasks.slalom.core import (
    SlalomContext,
    SlalomGeometry,
    homotopy_class,
    is_valid,
    make_slalom_contexts,
    task_space,
)
from settling.tasks.slalom.data import DataConfig, Split, evaluation_set, training_set
from settling.tasks.slalom.pairs import PairsConfig, critic_pairs
from settling.tasks.slalom.planner import EnergyConfig, PlannerConfig, analytic_energy

PAIRS_SPAWN_KEY = 0xC217      # the critic pairs' stream, apart from the contexts' training stream


@dataclass
class SlalomConfig(SlalomGeometry):
    """The slalom family (its geometry), its analytic energy, the planner, and the data of its learned models."""

    _target_: str = "settling.tasks.slalom.task.SlalomTask"   # the task's class
    energy: EnergyConfig = field(default_factory=EnergyConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    train_ks: List[int] = field(default_factory=lambda: [2, 3, 4, 5, 6])   # the K's models are trained on
    data: DataConfig = field(default_factory=DataConfig)
    reference_classes: int = 64    # classes the planner settles per evaluation context (the shortest reference)
    pairs: PairsConfig = field(default_factory=PairsConfig)

    def __post_init__(self):
        super().__post_init__()
        require(len(self.train_ks) > 0 and all(1 <= k <= self.k_max for k in self.train_ks), "train_ks",
                f"a non-empty list of values in 1..k_max={self.k_max}", list(self.train_ks))
        require(self.reference_classes >= 1, "reference_classes", ">= 1", self.reference_classes)


class SlalomTask(Task):
    """K circular obstacles between start and goal. ``score`` needs the contexts' ``reference_length``
    (the shortest planner demonstration) for the length ratio; evaluation sets carry it."""

    name = "slalom"
    Config = SlalomConfig

    def __init__(self, cfg: SlalomConfig = None, *, dtype=torch.float64, device="cpu", progress: bool = True):
        self.t = self.cfg = SlalomConfig() if cfg is None else cfg
        self.space = task_space(self.t).to(dtype=dtype, device=device)
        self.dtype, self.device, self.progress = dtype, device, progress
        self._training = None

    def contexts(self, seeds, k: int) -> SlalomContext:
        return make_slalom_contexts(seeds, k, self.t, dtype=self.dtype, device=self.device)

    def evaluation_set(self, k: int, seeds) -> tuple[SlalomContext, dict]:
        """The contexts ``seeds`` with K = k, carrying their shortest reference demonstration, and the demos;
        in the task's dtype and on its device."""
        ctx, demos = evaluation_set(self.t, k, [int(s) for s in seeds], progress=self.progress)
        return ctx.to(dtype=self.dtype, device=self.device), demos

    def score(self, output, contexts) -> dict:
        wp = output.paths
        clear = paths.clearances(wp, contexts.centres, contexts.radii, contexts.mask)
        valid = paths.is_valid(clear, wp, self.t.clearance) & ~output.diverged
        ref = contexts.reference_length
        ratio = paths.path_length(wp) / ref.to(wp) if ref is not None else torch.full_like(wp[:, 0, 0], float("nan"))
        return {"valid": valid, "diverged": output.diverged, "length_ratio": ratio,
                "smoothness": paths.smoothness(wp), "code": homotopy_class(wp, contexts),
                "collision_intensity": (clear.amin(-1) < self.t.clearance).double().mean(1)}

    def summarise(self, per_context: dict, contexts) -> dict:
        v = per_context["valid"]
        n, k = int(v.numel()), int(v.sum())
        lo, hi = wilson_interval(k, n)
        ratio = per_context["length_ratio"]
        return {"valid": k, "n": n, "success": k / n, "wilson95": [lo, hi],
                "length_ratio_valid": quantiles(ratio[v]),
                "length_within_5pct": float((ratio[v] <= 1.05).double().mean()) if k else None,
                "smoothness_valid_mean": float(per_context["smoothness"][v].mean()) if k else None,
                "collision_intensity": float(per_context["collision_intensity"].mean()),
                "diverged": int(per_context["diverged"].sum())}

    def sweep_point(self, per_context: dict) -> dict:
        """Success, and the valid paths' length ratio quantiles."""
        v = per_context["valid"]
        return {**super().sweep_point(per_context), **quantiles(per_context["length_ratio"][v])}

    def analytic_energy(self):
        return analytic_energy(self.space, self.t.energy)

    def analytic_terms(self) -> dict:
        """The analytic energy's parts, each weighted as in the sum: the barrier, the tension, and their total."""
        total = self.analytic_energy()
        return {"constraint": total.terms[0], "quality": total.terms[1], "total": total}

    def clearances(self, states, contexts) -> torch.Tensor:
        """(B,) each state's path's smallest distance to an obstacle edge."""
        wp = self.space.decode(states)
        return paths.clearances(wp, contexts.centres, contexts.radii, contexts.mask).flatten(1).amin(1)

    def alignment_regions(self, states, contexts) -> dict:
        """Colliding (closer than the clearance), in the barrier's margin, free beyond it; active: within it."""
        clear, t = self.clearances(states, contexts), self.t
        return {"colliding": clear < t.clearance, "margin": (clear >= t.clearance) & (clear < t.energy.margin),
                "free": clear >= t.energy.margin, "active": clear < t.energy.margin}

    # --- learning ---------------------------------------------------------------------------------
    def training_set(self) -> tuple[dict, object]:
        """The cached training set (contexts and demonstrations), built once per task."""
        if self._training is None:
            self._training = training_set(self.t, progress=self.progress)
        return self._training

    def model_kwargs(self) -> dict:
        return {"space": self.space.spec(),
                "features": {"dim": 4 * max(self.t.train_ks), "token_dim": 4, "token_scale": [1.0, 4.0, 8.0]}}

    def training_data(self, kind: str):
        data, _ = self.training_set()
        tr, ho = Split(data, "train"), Split(data, "heldout")
        if kind == "demonstrations":
            return tr.demonstrations(), ho.demonstrations()
        if kind == "critic_pairs":
            rng = np.random.default_rng(np.random.SeedSequence(self.t.data.seed, spawn_key=(PAIRS_SPAWN_KEY,)))
            init = self.t.planner.init_offset
            return (critic_pairs(tr, self.t, rng, self.t.pairs, init), critic_pairs(ho, self.t, rng, self.t.pairs, init))
        return super().training_data(kind)

    def mined_bad(self, states, contexts) -> torch.Tensor:
        """Invalid, or (``pairs.negatives='quality'``) valid but longer than ``positive_length_ratio`` x the
        context's shortest demonstration."""
        wp = self.space.decode(states)
        bad = ~is_valid(wp, contexts, self.t.clearance)
        if self.t.pairs.negatives == "quality":      # 'invalid_only': a valid settled path is never a negative
            bad = bad | (paths.path_length(wp) > self.t.pairs.positive_length_ratio * contexts.reference_length)
        return bad

    def record(self, kind: str) -> dict:
        """The task's config, less where its data is cached and what only the evaluation reads; a model fitted to
        demonstrations does not depend on how the critic's pairs are drawn."""
        cfg = asdict(self.t)
        cfg["data"] = {k: v for k, v in cfg["data"].items() if k != "cache_dir"}
        cfg.pop("reference_classes")
        cfg.pop("_target_")
        cfg["planner"]["operator"] = operator_record(cfg["planner"]["operator"])
        if kind != "critic_pairs":
            cfg.pop("pairs")
        return cfg

