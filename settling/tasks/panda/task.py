"""The Panda task for the harness: ``PandaTask`` (its config: ``config.PandaConfig``).

A context is one MotionBenchMaker problem (``energy.PandaContext``); the state is a 16-waypoint joint-space path's
deviation from the straight line between the problem's start and goal, (W - 2) x 7 numbers. A method's path is
judged by PyBullet on the robot's meshes (``judge.Judge``), never by an energy. The test problems are 50 per
family (``problems.split``); the training problems and their demonstrations come from the other 50
(``data.training_set``).

Fixed components a method may name: ``analytic`` (the sphere-model energy, ``energy.PathEnergy``),
``straight`` (the straight line, the proposal of a CHOMP-like baseline), ``sphere_model`` (its verdict) and
``nearest`` (the nearest training demonstrations as a sampler, ``retrieval.NearestDemonstrations``).
"""
from __future__ import annotations

from pathlib import Path
from dataclasses import asdict
from typing import Optional

import numpy as np
import torch

from settling.errors import ConfigError, require
from settling.logs import get_logger
from settling.stats import quantiles, wilson_interval
from settling.states import Euclidean
from settling.tasks.base import CriticPairs, Demonstrations, Task
from settling.tasks.joints import StraightLine
from settling.tasks.panda import problems as P
from settling.tasks.panda.config import PandaConfig
from settling.tasks.panda.data import problem_from, training_set
from settling.tasks.panda.energy import TOKEN, PandaContext, PathEnergy, SphereVerdict
from settling.tasks.panda.judge import FINGER_OPEN, Judge
from settling.tasks.panda.runs import read_paths
from settling.tasks.panda.kinematics import SphereArm
from settling.tasks.panda.pairs import critic_pairs
from settling.tasks.panda.retrieval import NearestDemonstrations

log = get_logger(__name__)
PAIRS_SPAWN_KEY = 0xC218


class PandaTask(Task):
    name = "panda"
    Config = PandaConfig

    def __init__(self, cfg: PandaConfig = None, *, dtype=torch.float64, device="cpu", progress: bool = True,
                 problems: Optional[tuple] = None, robot: Optional[Path] = None):
        """``problems`` (train {family: problems}, test {family: problems}) and ``robot`` (the sphere URDF) replace
        the benchmark's (fetched into ``cache_dir`` and split by ``split_seed``): a task on a few problems."""
        self.t = self.cfg = PandaConfig() if cfg is None else cfg
        self.dtype, self.device, self.progress = dtype, device, progress
        if problems is None:
            self.root = P.fetch(self.t.cache_dir)
            robot = self.root / "panda_spherized.urdf"
            train, test = P.split(P.load(self.root), self.t.test_per_family, self.t.split_seed)
        else:
            train, test = problems
        self.robot = Path(robot)
        self.train_split = {f: ps[: self.t.train_limit] for f, ps in train.items()}
        self.problems = {"test": [p for f in P.FAMILIES for p in test.get(f, [])[: self.t.test_limit]], "train": None}
        self.max_primitives = max(len(p.obstacles) for ps in (*train.values(), *test.values()) for p in ps)
        self.space = Euclidean((self.t.waypoints - 2) * P.ARM)
        self.arm = SphereArm(self.robot, dtype, fingers=FINGER_OPEN)    # the judge's fingers
        self._judge = None
        self._training = None

    # --- contexts and the judge -------------------------------------------------------------------
    def judge_settings(self) -> dict:
        """The judge's keyword arguments from the task's config (the planner's world is built with them too)."""
        return {"resolution": self.t.resolution, "goal_slack": self.t.goal_slack,
                "self_collision": self.t.self_collision, "goal_rule": self.t.goal_rule}

    @property
    def judge(self) -> Judge:
        if self._judge is None:
            self._judge = Judge(**self.judge_settings())
        return self._judge

    def context_of(self, split: str, indices=None) -> PandaContext:
        probs = self.problems[split] if split == "test" else self.training_problems()
        idx = list(range(len(probs))) if indices is None else [int(i) for i in indices]
        ctx = PandaContext.of([probs[i] for i in idx], waypoints=self.t.waypoints, seeds=idx, dtype=self.dtype,
                              pad=self.max_primitives, split=split)
        return ctx.to(device=self.device)

    def contexts(self, split: str = "test", indices=None) -> PandaContext:
        """``split``: 'test' (the held-out benchmark problems), 'train' (every training problem) or 'validation'
        (the training originals held out of training, ``data.heldout`` of them: where a config is chosen, never on a
        test problem; their copies are held out of training too, but are not validation contexts)."""
        require(split in ("test", "train", "validation"), "split", "test, train or validation", split)
        if split == "validation":
            rows = self._rows(heldout=True, originals=True)
            return self.context_of("train", rows if indices is None else [rows[int(i)] for i in indices])
        return self.context_of(split, indices)

    def problem(self, ctx: PandaContext, i: int) -> P.Problem:
        probs = self.problems["test"] if ctx.split == "test" else self.training_problems()
        return probs[int(ctx.seeds[i])]

    def saved_paths(self, path, ctx: PandaContext) -> dict:
        """A run's ``paths/<method>.pt`` (``read_paths``), checked to hold ``ctx``'s problems in its order, with this
        task's waypoints (a ConfigError naming the file otherwise)."""
        saved = read_paths(path, self.t.waypoints)
        ids = [self.problem(ctx, i).id for i in range(len(ctx))]
        if ids != list(saved["problem"]):
            raise ConfigError(f"{path} holds other problems than the ones asked for ({len(saved['problem'])} against "
                              f"{len(ids)}; first {saved['problem'][:1]} against {ids[:1]}): pass the split the run "
                              f"was made on")
        return saved

    def judge_at(self, resolution: float) -> Judge:
        """A judge like the task's, checking at ``resolution`` rad (kept, one per resolution)."""
        if resolution == self.t.resolution:
            return self.judge
        judges = self.__dict__.setdefault("_judges", {})
        if resolution not in judges:
            judges[resolution] = Judge(**{**self.judge_settings(), "resolution": resolution})
        return judges[resolution]

    def judge_paths(self, paths: torch.Tensor, ctx: PandaContext, resolution: float | None = None) -> dict:
        """Per path (B, W, 7): 'valid' (the judge), 'in_limits', 'collision_intensity' (the share of its waypoints
        in collision, the anchors' metric). ``resolution``: judged at that step instead (rad)."""
        judge = self.judge if resolution is None else self.judge_at(resolution)
        q = paths.detach().cpu().double().numpy()
        valid, limits, own = np.zeros(len(q), dtype=bool), np.zeros(len(q), dtype=bool), np.zeros(len(q), dtype=bool)
        intensity = np.ones(len(q))
        last = None
        for i in np.argsort(ctx.seeds.cpu().numpy(), kind="stable"):            # one scene load per problem
            prob = self.problem(ctx, i)
            if prob is not last:
                judge.set_scene(prob)
                last = prob
            if np.isfinite(q[i]).all():                                         # a diverged path is invalid
                v = judge.check(q[i])
                valid[i], limits[i], intensity[i], own[i] = v.valid, v.in_limits, v.colliding.mean(), v.self_collision
        return {"valid": torch.from_numpy(valid), "in_limits": torch.from_numpy(limits),
                "collision_intensity": torch.from_numpy(intensity), "self_collision": torch.from_numpy(own)}

    def score(self, output, contexts) -> dict:
        paths = contexts.path(output.paths)
        judged = self.judge_paths(paths, contexts)
        step = torch.diff(paths.double(), dim=1)
        return {"valid": judged["valid"] & ~output.diverged.cpu(), "diverged": output.diverged.cpu(),
                "in_limits": judged["in_limits"], "collision_intensity": judged["collision_intensity"],
                "self_collision": judged["self_collision"], "length": step.norm(dim=-1).sum(1).cpu(),
                "smoothness": ((paths.shape[1] - 1) * step.pow(2).sum((1, 2))).cpu(),
                "family": contexts.family.cpu()}

    def summarise(self, per_context: dict, contexts) -> dict:
        v = per_context["valid"]
        n, k = int(v.numel()), int(v.sum())
        lo, hi = wilson_interval(k, n)
        return {"success": k / n, "valid": k, "n": n, "wilson95": [lo, hi],
                "length_valid": quantiles(per_context["length"][v]),
                "smoothness_valid_mean": float(per_context["smoothness"][v].mean()) if k else None,
                "collision_intensity": float(per_context["collision_intensity"].mean()),
                "out_of_limits": int((~per_context["in_limits"]).sum()),
                "self_collision": int(per_context["self_collision"].sum()) if "self_collision" in per_context else None,
                "diverged": int(per_context["diverged"].sum())}

    def sweep_point(self, per_context: dict) -> dict:
        """Success overall and per family."""
        v, fam = per_context["valid"], per_context["family"]
        return {**super().sweep_point(per_context),
                "per_family": {f: float(v[fam == i].double().mean()) for i, f in enumerate(P.FAMILIES)
                               if bool((fam == i).any())}}

    def analytic_terms(self) -> dict:
        return self.analytic_energy().terms()

    def alignment_regions(self, states, contexts) -> dict:
        """Paths whose spheres touch a primitive ('contact'), come within the analytic margin ('margin') or clear
        it ('free'); active: within the margin. The analytic energy is a model of the judge, not the judge."""
        energy = self.analytic_energy()
        clear = energy.nearest(states, contexts)
        return {"contact": clear < 0, "margin": (clear >= 0) & (clear < energy.margin), "free": clear >= energy.margin,
                "active": clear < energy.margin}

    def analytic_energy(self, substeps: int = 0):
        """The analytic energy; ``substeps`` > 0 reads that many configurations in every segment instead."""
        e = self.t.energy
        sub, ends = (substeps, max(substeps, e.ends)) if substeps else (e.substeps, e.ends)
        return PathEnergy(self.arm, self.judge.lower, self.judge.upper, margin=e.margin, collision=e.collision,
                          smooth=e.smooth, limits=e.limits, substeps=sub, ends=ends,
                          goal_allowance=e.goal_allowance, spacing=e.spacing, goal_rule=self.t.goal_rule)

    def fixed_components(self) -> dict:
        v = self.t.verdict
        return {**super().fixed_components(), "straight": StraightLine(self.space.dim),
                "sphere_model": SphereVerdict(self.analytic_energy(v.substeps), v.clearance),
                "nearest": NearestDemonstrations(self.demonstration_bank)}

    def demonstration_bank(self) -> tuple:
        """(paths (M, W, 7), family (M,)): the demonstrations of the training problems trained on (not the ones
        held out for validation), what the ``nearest`` sampler draws from."""
        data, _ = self.training_set()
        probs = self.training_problems()
        keep = torch.isin(data["problem"], torch.tensor(self._rows(heldout=False), dtype=torch.int64))
        family = torch.tensor([P.FAMILIES.index(probs[int(i)].family) for i in data["problem"][keep]])
        return data["paths"][keep].to(self.dtype), family

    # --- learning ---------------------------------------------------------------------------------
    def training_set(self):
        """(data, path): the cached training problems and demonstrations (``data.training_set``)."""
        if self._training is None:
            bars = []

            def tick(done, total):                   # called only while the set is being built (not when cached)
                if not self.progress:
                    return
                if not bars:
                    from settling.progress import progress as progress_bar
                    bars.append(progress_bar(total=total, desc="panda: building the training set (problems planned)"))
                bars[0].update(done - bars[0].n)      # update, not refresh: a redirected log gets a line a while
            self._training = training_set(self.train_split, self.t.data, waypoints=self.t.waypoints,
                                          cache_dir=self.t.cache_dir, progress=tick, judge=self.judge_settings())
            for bar in bars:
                bar.close()
        return self._training

    def training_problems(self) -> list:
        if self.problems["train"] is None:
            data, _ = self.training_set()
            self.problems["train"] = [problem_from(d) for d in data["problems"]]
        return self.problems["train"]

    def model_kwargs(self) -> dict:
        scale = [1.0] * (TOKEN - 1)
        return {"space": self.space.spec(),
                "features": {"dim": 2 * P.ARM + TOKEN * self.max_primitives, "global_dim": 2 * P.ARM,
                             "token_dim": TOKEN, "token_scale": scale,
                             "robot": str(self.robot), "fingers": FINGER_OPEN}}

    def _rows(self, heldout: bool, originals: bool = False) -> list:
        """The training problems held out of training (``heldout``) or trained on, by their index (``originals``:
        only the benchmark's own problems, not their copies)."""
        data = self.training_set()[0]
        held = data["heldout"] if heldout else ~data["heldout"]
        if originals:
            held = held & torch.tensor([d["copy"] == 0 for d in data["problems"]], dtype=torch.bool)
        return torch.nonzero(held).flatten().tolist()

    def _split(self, which: str):
        data, _ = self.training_set()
        self.training_problems()
        rows = self._rows(heldout=which == "heldout")
        ctx = self.context_of("train", rows)
        local = {int(r): i for i, r in enumerate(rows)}
        keep = torch.tensor([int(p) in local for p in data["problem"]], dtype=torch.bool)
        ci = torch.tensor([local[int(p)] for p in data["problem"][keep]], dtype=torch.int64)
        full = ctx[ci]
        states = full.state_of(data["paths"][keep].to(self.dtype))
        return ctx, states, ci, data["paths"][keep]

    def training_data(self, kind: str):
        if kind == "demonstrations":
            out = []
            for which in ("train", "heldout"):
                ctx, states, ci, paths = self._split(which)
                step = torch.diff(paths, dim=1)
                out.append(Demonstrations(ctx, states.float(), ci, length=step.norm(dim=-1).sum(1)))
            return tuple(out)
        if kind == "critic_pairs":
            rng = np.random.default_rng(np.random.SeedSequence(self.t.data.seed, spawn_key=(PAIRS_SPAWN_KEY,)))
            return tuple(self._pairs(which, rng) for which in ("train", "heldout"))
        return super().training_data(kind)

    def _pairs(self, which: str, rng) -> CriticPairs:
        ctx, states, ci, _ = self._split(which)
        return critic_pairs(ctx, states, ci, self.t.pairs, self.t.waypoints, self.judge_paths, self.dtype, rng)

    def mined_bad(self, states, contexts) -> torch.Tensor:
        """The judge's verdict: a settled path it rejects."""
        return ~self.judge_paths(contexts.path(states), contexts)["valid"]

    def record(self, kind: str) -> dict:
        cfg = asdict(self.t)
        for k in ("cache_dir", "test_limit", "_target_"):     # train_limit stays: it changes the training set
            cfg.pop(k)
        cfg["data"]["planner"].pop("workers")
        cfg["data"].pop("chunk")            # how the training set is built in pieces, not what it holds
        cfg.pop("energy")                   # no training set reads the analytic energy or the verdict
        cfg.pop("verdict")
        if kind != "critic_pairs":
            cfg.pop("pairs")
        return cfg

