"""The planar arm for the harness: ``ArmTask`` and its config.

Its geometry and judge are ``core``, its analytic energy ``energy``, its planner, data sets and critic pairs
``data``, its critic ``critic``; the experiment that runs every model family and method on it is ``experiment``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import List

import numpy as np
import torch

from settling.errors import require
from settling.operator import operator_record
from settling.states import Euclidean
from settling.stats import quantiles, wilson_interval
from settling.tasks.arm import data as arm_data
from settling.tasks.arm.core import JOINTS, TOKEN, ArmGeometry, judge, mode_code
from settling.tasks.arm.energy import ArmEnergy, EnergyConfig
from settling.tasks.base import Task
from settling.tasks.joints import StraightLine

PAIRS_SPAWN_KEY = 0xA2C0      # the critic pairs' stream


@dataclass
class ArmConfig(ArmGeometry):
    """The arm and its discs, its analytic energy, the planner, and the data of its learned models."""

    _target_: str = "settling.tasks.arm.task.ArmTask"   # the task's class
    energy: EnergyConfig = field(default_factory=EnergyConfig)
    planner: arm_data.PlannerConfig = field(default_factory=arm_data.PlannerConfig)
    train_ks: List[int] = field(default_factory=lambda: [2, 3, 4])   # the K's models are trained on
    data: arm_data.DataConfig = field(default_factory=arm_data.DataConfig)
    pairs: arm_data.PairsConfig = field(default_factory=arm_data.PairsConfig)

    def __post_init__(self):
        super().__post_init__()
        require(len(self.train_ks) > 0 and all(1 <= k <= self.k_max for k in self.train_ks), "train_ks",
                f"a non-empty list of values in 1..k_max={self.k_max}", list(self.train_ks))


class ArmTask(Task):
    """A three-link planar arm from a start to a goal configuration among K discs."""

    name = "arm"
    Config = ArmConfig

    def __init__(self, cfg: ArmConfig = None, *, dtype=torch.float64, device="cpu", progress: bool = True):
        self.t = self.cfg = ArmConfig() if cfg is None else cfg
        self.space = Euclidean((self.t.waypoints - 2) * JOINTS)
        self.dtype, self.device, self.progress = dtype, device, progress
        self._training = None

    def evaluation_set(self, k: int, seeds) -> tuple:
        """The contexts ``seeds`` with K = k that the planner solves (the reference), and its plans for them."""
        ctx, plans = arm_data.evaluation_set(self.t, k, [int(s) for s in seeds], progress=self.progress)
        solved = torch.nonzero(plans["n_demos"] > 0).flatten()
        return ctx[solved].to(dtype=self.dtype), {"drawn": len(ctx), "solved": len(solved),
                                                  "modes": plans["n_demos"][solved]}

    def score(self, output, contexts) -> dict:
        paths = contexts.path(output.paths)
        j = judge(paths, contexts, self.t)
        step = torch.diff(paths, dim=1)
        return {"valid": j["valid"] & ~output.diverged, "diverged": output.diverged, "in_limits": j["in_limits"],
                "collision_intensity": j["collision_intensity"], "length": step.norm(dim=-1).sum(1),
                "smoothness": (paths.shape[1] - 1) * step.pow(2).sum((1, 2)), "code": mode_code(paths, contexts)}

    def summarise(self, per_context: dict, contexts) -> dict:
        v = per_context["valid"]
        n, k = int(v.numel()), int(v.sum())
        lo, hi = wilson_interval(k, n)
        return {"valid": k, "n": n, "success": k / n, "wilson95": [lo, hi],
                "length_valid": quantiles(per_context["length"][v]),
                "collision_intensity": float(per_context["collision_intensity"].mean()),
                "out_of_limits": int((~per_context["in_limits"]).sum()), "diverged": int(per_context["diverged"].sum())}

    def analytic_energy(self):
        return ArmEnergy(self.t, self.t.energy)

    def analytic_terms(self) -> dict:
        return self.analytic_energy().terms()

    def alignment_regions(self, states, contexts) -> dict:
        """Paths in contact with a disc, within the analytic margin of one, or clear of it; active: within it."""
        e = self.analytic_energy()
        clear = e.nearest(states, contexts)
        return {"contact": clear < 0, "margin": (clear >= 0) & (clear < e.margin), "free": clear >= e.margin,
                "active": clear < e.margin}

    def fixed_components(self) -> dict:
        return {**super().fixed_components(), "straight": StraightLine(self.space.dim)}

    # --- learning ---------------------------------------------------------------------------------
    def training_set(self):
        if self._training is None:
            self._training = arm_data.training_set(self.t, progress=self.progress)
        return self._training

    def model_kwargs(self) -> dict:
        return {"space": self.space.spec(),
                "features": {"dim": 2 * JOINTS + TOKEN * self.t.k_max, "global_dim": 2 * JOINTS, "token_dim": TOKEN,
                             "token_scale": [1.0, 1.0, 8.0], "links": list(self.t.links),
                             "limits": list(self.t.limits)}}

    def _split(self, which: str):
        data, _ = self.training_set()
        return arm_data.split(data, which, self.t.waypoints)

    def training_data(self, kind: str):
        if kind == "demonstrations":
            return tuple(arm_data.demonstrations(*self._split(w)) for w in ("train", "heldout"))
        if kind == "critic_pairs":
            rng = np.random.default_rng(np.random.SeedSequence(self.t.data.seed, spawn_key=(PAIRS_SPAWN_KEY,)))
            return tuple(arm_data.critic_pairs(*self._split(w), self.t, self.t.pairs, rng)
                         for w in ("train", "heldout"))
        return super().training_data(kind)

    def mined_bad(self, states, contexts) -> torch.Tensor:
        """The judge's verdict: a settled path it rejects."""
        return ~judge(contexts.path(states), contexts, self.t)["valid"]

    def record(self, kind: str) -> dict:
        cfg = asdict(self.t)
        cfg["data"].pop("cache_dir")
        cfg.pop("_target_")
        cfg["planner"]["operator"] = operator_record(cfg["planner"]["operator"])
        if kind != "critic_pairs":
            cfg.pop("pairs")
        return cfg

