"""The Panda task's training problems and their demonstrations, with no leakage from the test problems.

Per family, ``problems.split`` holds out 50 of the 100 problems as the test set: evaluated only, never perturbed,
never planned on for training. The training problems are the other 50 of each family, each used as it is and in
``variants`` perturbed copies, made the way MotionBenchMaker's generator varies a scene: the whole scene turned
about the robot's base axis (z) by N(0, ``yaw``) and shifted by N(0, ``shift``) in x and y, and every object
moved by N(0, ``jitter``) on its own. A copy is kept when its start has no contact and its goal no deeper contact
than ``max_goal_depth`` (the originals' grasps touch their target by up to 19 mm), re-drawn up to 20 times.
Start and goal stay the problem's joint configurations.

Each training problem is planned ``repeats`` times by RRT-Connect (``planner.plan_many``); a plan whose
waypoint path the judge passes is a demonstration. The set is cached under ``<cache_dir>/panda`` by a hash
of everything that made it.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import List

import numpy as np
import torch

from settling.cache import cached
from settling.errors import require
from settling.logs import get_logger
from settling.tasks.base import training_rng
from settling.tasks.panda.judge import Judge
from settling.tasks.panda.planner import PlannerConfig, plan_many
from settling.tasks.panda.problems import FAMILIES, Primitive, Problem

log = get_logger(__name__)
FORMAT_VERSION = 2                 # 2: the judge's self-collision and last-segment goal rule, the planner's tries


@dataclass
class DataConfig:
    """The training problems and their demonstrations."""

    seed: int = 0                    # the training stream (perturbations, the planner's seeds)
    variants: int = 1                # perturbed copies of each training problem, beside the original
    repeats: int = 1                 # plans per training problem
    shift: float = 0.02              # the scene's shift in x and y (m, std)
    yaw: float = 0.05                # the scene's turn about the base's z axis (rad, std)
    jitter: float = 0.01             # each object's own shift (m, std)
    max_goal_depth: float = 0.02     # a copy's goal may touch an object by at most this (m)
    heldout: float = 0.1             # share of the training problems (whole originals, with their copies) held out
    planner: PlannerConfig = field(default_factory=PlannerConfig)

    def __post_init__(self):
        require(self.seed >= 0, "seed", ">= 0", self.seed)
        require(self.variants >= 0, "variants", ">= 0", self.variants)
        require(self.repeats >= 1, "repeats", ">= 1", self.repeats)
        for key in ("shift", "yaw", "jitter", "max_goal_depth"):
            require(getattr(self, key) >= 0, key, ">= 0", getattr(self, key))
        require(0 < self.heldout < 1, "heldout", "in (0, 1)", self.heldout)


def _quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def perturb(problem: Problem, rng: np.random.Generator, cfg: DataConfig, copy: int) -> Problem:
    """One perturbed copy of ``problem`` (its index is kept; ``copy`` >= 1 marks it)."""
    yaw = rng.normal(0, cfg.yaw)
    shift = np.array([*rng.normal(0, cfg.shift, 2), 0.0])
    c, s = math.cos(yaw), math.sin(yaw)
    turn = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    prims = []
    for p in problem.obstacles:
        x, y, z = p.position
        pos = np.array([c * x - s * y, s * x + c * y, z]) + shift + rng.normal(0, cfg.jitter, 3)
        prims.append(replace(p, position=tuple(float(v) for v in pos), orientation=_quat_mul(turn, p.orientation)))
    return replace(problem, obstacles=tuple(prims), copy=copy)


def ends_ok(problem: Problem, judge: Judge, max_goal_depth: float) -> bool:
    """The start touches nothing, the goal nothing deeper than ``max_goal_depth``, neither the arm itself, both
    within the limits."""
    for q in (problem.start, problem.goal):
        if np.any(np.asarray(q) < judge.lower - 1e-9) or np.any(np.asarray(q) > judge.upper + 1e-9):
            return False
    judge.set_scene(problem)
    (start, start_self), (goal, goal_self) = judge.detect(problem.start), judge.detect(problem.goal)
    return not (start or start_self or goal_self) and all(d <= max_goal_depth for d in goal.values())


def training_problems(train: dict, cfg: DataConfig, judge: dict | None = None) -> List[Problem]:
    """The training problems: every original of ``train`` ({family: problems}) and its valid perturbed copies, in a
    fixed order (family, original, copy)."""
    rng = training_rng(cfg.seed)
    out = []
    with Judge(**(judge or {})) as judge:
        for family in FAMILIES:
            for prob in train.get(family, []):
                children = rng.spawn(1)[0]
                out.append(prob)                          # an original as it is (its ends are the benchmark's)
                for copy in range(1, cfg.variants + 1):
                    for _ in range(20):
                        cand = perturb(prob, children, cfg, copy)
                        if ends_ok(cand, judge, cfg.max_goal_depth):
                            out.append(cand)
                            break
    return out


def problem_record(p: Problem) -> dict:
    return {"family": p.family, "index": p.index, "copy": p.copy, "start": list(p.start), "goal": list(p.goal),
            "obstacles": [[o.name, o.kind, list(o.dims), list(o.position), list(o.orientation)] for o in p.obstacles]}


def problem_from(d: dict) -> Problem:
    return Problem(d["family"], int(d["index"]), tuple(Primitive(n, k, tuple(di), tuple(po), tuple(qu))
                                                       for n, k, di, po, qu in d["obstacles"]),
                   tuple(d["start"]), tuple(d["goal"]), copy=int(d["copy"]))


def training_set(train: dict, cfg: DataConfig, *, waypoints: int, cache_dir: str, progress=None,
                 judge: dict | None = None):
    """(data, path): {'problems': [record], 'paths' (M, W, 7) float64, 'problem' (M,) int64 index, 'heldout' (N,)
    bool per problem, 'stats'}; cached. ``judge``: the judge's settings (``PandaTask.judge_settings``)."""
    spec = {"kind": "panda-train", "format_version": FORMAT_VERSION, "data": asdict(cfg), "waypoints": waypoints,
            "train": {f: [p.index for p in ps] for f, ps in train.items()}, "judge": judge or {}}
    digest = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]
    path = Path(cache_dir).expanduser() / "panda" / f"panda-train-{digest}.pt"

    def build():
        probs = training_problems(train, cfg, judge)
        log.info("panda: %d training problems (%d originals + %d perturbed copies); planning %d x %d",
                 len(probs), sum(p.copy == 0 for p in probs), sum(p.copy > 0 for p in probs), len(probs), cfg.repeats)
        plans = plan_many(probs, cfg.planner, waypoints=waypoints, seed=cfg.seed, repeats=cfg.repeats,
                          progress=progress, judge=judge)
        keep = [(i // cfg.repeats, r["path"]) for i, r in enumerate(plans) if r["path"] is not None]
        originals = sorted({(p.family, p.index) for p in probs})
        held = set(map(tuple, np.array(originals, dtype=object)[
            np.random.default_rng(cfg.seed).permutation(len(originals))[: max(1, round(cfg.heldout * len(originals)))]
        ].tolist()))
        return {"problems": [problem_record(p) for p in probs],
                "paths": torch.tensor(np.stack([k[1] for k in keep]), dtype=torch.float64),
                "problem": torch.tensor([k[0] for k in keep], dtype=torch.int64),
                "heldout": torch.tensor([(p.family, p.index) in held for p in probs]),
                "stats": {"plans": len(plans), "found": sum(r["found"] for r in plans), "valid": len(keep),
                          "seconds": float(sum(r["seconds"] for r in plans)),
                          "checks_median": float(np.median([r["checks"] for r in plans])),
                          "no_plan": sum(r["reason"] == "no_plan" for r in plans),
                          "rejected": sum(r["reason"] == "rejected" for r in plans)}}

    return cached(path, spec, build, key="task.cache_dir"), path
