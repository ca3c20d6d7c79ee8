"""The Panda's analyses, each an experiment that composes ``experiment=panda`` (its task, its operator and every other
key have that one source) and adds a few keys of its own (``--help`` lists them):

    python eval/evaluate.py experiment=panda_data                                 # the training set alone
    python eval/evaluate.py experiment=panda_modes source=runs/panda/latest       # Theorem 1 on the robot (modes.py)
    python eval/evaluate.py experiment=panda_refine source=<run> row=<method>     # a run's paths refined (a trial)
    python eval/evaluate.py experiment=panda_select source=<run> "select=[energy]"  # a row's candidates picked again
    python eval/evaluate.py experiment=panda_energy_trials task.energy.substeps=8 # one analytic-energy config
    python eval/evaluate.py experiment=panda_energy_bench                         # the analytic energy's speed
    python eval/evaluate.py experiment=panda_energy_bench energy=critic models_dir=<a run's models>  # the critic's

Each writes ``metrics.json`` and ``table.md`` into its own run folder (``runs/<name>/<time>``), as every experiment
does. A source run's paths file is read and checked when the config is built, before any work.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from settling.energies.base import Energy
from settling.errors import ConfigError, require
from settling.experiments.analysis import RULES
from settling.experiments.evaluator import Experiment
from settling.harness import method_generator
from settling.methods.multistart import check_select
from settling.learning.checkpoints import load_model
from settling.methods.settling import Settling
from settling.reporting.reporter import Reporter
from settling.states import Euclidean
from settling.tasks.panda.energy import densify
from settling.tasks.panda.experiment import PandaExperimentConfig
from settling.tasks.panda.pairs import bent
from settling.tasks.panda.problems import FAMILIES
from settling.tasks.panda.rows import rank, read_on_grid, scores_of
from settling.tasks.panda.runs import read_metrics, read_paths
from settling.tasks.panda.task import PandaTask


@dataclass
class RunPathsConfig(PandaExperimentConfig):
    """``experiment=panda``'s keys, and the run whose returned paths an analysis reads."""

    source: str = ""                 # an experiment=panda run's folder (it holds paths/<method>.pt)
    row: str = "predict-mse"         # the row (method) of that run whose returned paths are read

    def __post_init__(self):
        super().__post_init__()
        require(bool(self.source), "source", "an experiment=panda run's folder (source=runs/panda/latest)",
                self.source)
        read_paths(self.paths_file, self.task.waypoints)   # a file that is not a run's paths: one line, no work

    @property
    def paths_file(self) -> Path:
        return Path(self.source).expanduser() / "paths" / f"{self.row}.pt"


def score_model_file(cfg) -> Path:
    """The trained ``score_model``'s checkpoint under ``models_dir`` (an ``experiment=panda`` run's models); a
    ConfigError where there is none."""
    path = Path(cfg.models_dir or "").expanduser() / cfg.score_model / "checkpoints" / "last.pt"
    require(path.exists(), "models_dir", f"the run's models, holding a trained {cfg.score_model} "
            f"(<models_dir>/{cfg.score_model}/checkpoints/last.pt; an experiment=panda run's models)", cfg.models_dir)
    return path


class PandaAnalysis(Experiment):
    """An analysis on the Panda task of ``experiment=panda``: its ``own`` stage is the whole of it."""

    def make_task(self, progress: bool = True) -> PandaTask:
        self.task = PandaTask(self.cfg.task, dtype=self.cfg.torch_dtype, progress=progress)
        return self.task


class Data(PandaAnalysis):
    """Build (or find) the training set that ``experiment=panda`` with the same overrides uses: the training
    originals, their perturbed copies with goals re-solved by IK, and their RRT-Connect demonstrations, in cached
    chunks (a killed build resumes)."""

    name = "panda_data"
    Config = PandaExperimentConfig

    def own(self) -> dict:
        data, path = self.make_task().training_set()
        return {"training_set": {"path": str(path), "mib": path.stat().st_size / 2 ** 20,
                                 "problems": len(data["problems"]), **data["stats"]}}

    def report(self, rep: Reporter) -> None:
        s = self.metrics["training_set"]
        rep.section("The Panda training set", [
            f"{s['path']} ({s['mib']:.1f} MiB): {s['problems']} problems, {s['valid']} demonstrations from "
            f"{s['plans']} plans; {s['heldout_originals']} originals held out; built in {s['build_seconds']:.0f} s",
            "", "| family | originals | copies | plans | demonstrations | clusters median / mean |", "|---|---|---|---|---|---|",
            *(f"| {f} | {r['originals']} | {r['copies']} | {r['plans']} | {r['demonstrations']} | "
              f"{r['clusters_median']:g} / {r['clusters_mean']:.2f} |" for f, r in s["per_family"].items())])


def finer(paths: torch.Tensor, factor: int) -> torch.Tensor:
    """(B, (W - 1) factor + 1, 7): every segment of ``paths`` (B, W, 7) cut into ``factor`` equal pieces."""
    W = paths.shape[1]
    t = torch.linspace(0, W - 1, (W - 1) * factor + 1, dtype=paths.dtype)
    i = t.floor().long().clamp(max=W - 2)
    a = (t - i)[None, :, None]
    return paths[:, i] * (1 - a) + paths[:, i + 1] * a


@dataclass
class RefineConfig(RunPathsConfig):
    factor: int = 2                  # pieces per segment (2: the midpoints added)

    def __post_init__(self):
        require(self.factor >= 1, "factor", ">= 1", self.factor)
        super().__post_init__()                     # the paths file last: the values first, then the disk


class Refine(PandaAnalysis):
    """A run's returned paths, each segment cut into ``factor`` (the new waypoints on the straight line between the
    old), settled again on the analytic energy with ``operator`` (no tie-break: a refinement starts from a settled
    path), and judged before and after; and how many of the paths the sphere model's verdict calls free. Run it on
    a validation run (``split=validation``, the default here), where a trial may be chosen; on test it is a report."""

    name = "panda_refine"
    Config = RefineConfig

    def own(self) -> dict:
        cfg = self.cfg
        task = self.make_task()
        ctx = task.contexts(cfg.split)
        coarse = task.saved_paths(cfg.paths_file, ctx)["waypoints"].to(task.dtype)
        fine = finer(coarse, cfg.factor)
        fine_ctx = dataclasses.replace(ctx, waypoints=fine.shape[1])
        start = fine_ctx.state_of(fine)
        settling = Settling(Euclidean(start.shape[1]), None, task.analytic_energy(), cfg.operator)
        with self.timed("refine_s"):
            state = settling.relax(start, fine_ctx, tie_break=torch.zeros_like(start)).info["state"]
        before = task.judge_paths(coarse, ctx)["valid"]
        after = task.judge_paths(fine_ctx.path(state), fine_ctx)["valid"]
        free = task.fixed_components()["sphere_model"](ctx.state_of(coarse), ctx)
        free = free if free.dtype == torch.bool else free == 0
        return {"refine": {"paths": str(cfg.paths_file), "problems": len(before), "waypoints": fine.shape[1],
                           "before": int(before.sum()), "after": int(after.sum()),
                           "gained": int((after & ~before).sum()), "lost": int((before & ~after).sum()),
                           "verdict_free": int(free.sum()), "verdict_free_valid": int((free & before).sum()),
                           "verdict_not_free_valid": int((~free & before).sum())}}

    def report(self, rep: Reporter) -> None:
        r, n = self.metrics["refine"], self.metrics["refine"]["problems"]
        rep.section(f"Refinement of {r['paths']}", [
            f"before: {r['before']}/{n} valid; refined ({r['waypoints']} waypoints, {self.cfg.operator.steps} steps, "
            f"{self.timing['refine_s']:.0f} s): {r['after']}/{n}, gained {r['gained']}, lost {r['lost']}",
            f"the verdict calls {r['verdict_free']} free, {r['verdict_free_valid']} of them valid; of the "
            f"{n - r['verdict_free']} it does not, {r['verdict_not_free_valid']} valid"])


@dataclass
class SelectConfig(RunPathsConfig):
    """``experiment=panda``'s keys (``select``, ``score_model``, ``models_dir``), and the run's row whose candidates
    are picked again."""

    row: str = "settle-mdn8nearest8-prim-tol"

    def __post_init__(self):
        super().__post_init__()
        saved = read_paths(self.paths_file, self.task.waypoints)
        require(CANDIDATE_KEYS <= set(saved), "row", f"a row that picked among candidates and saved them "
                f"({sorted(CANDIDATE_KEYS)}; runs from 2026-12-25 on)", f"{self.row} of {self.source}")
        score_model_file(self)


CANDIDATE_KEYS = {"candidate_states", "candidate_valid", "candidate_grade"}


class Select(PandaAnalysis):
    """A row's saved candidates picked again by the learned scores of ``select`` (``rows.select``'s rule, by
    ``score_model``: the critic), with no settling and no judge: each candidate's verdict was saved with it. The
    strict and verified counts under ``select`` and under every rule of ``RULES``, with the score model read on the
    experiment's grid (``score_substeps``, ``score_ends``), the oracle, and under the run's own rule and grid the
    run's count again (``same_as_run``: a check). A multi-start whose energy is not ``score_model`` is
    refused. A rule is chosen on a validation run; on test this is a report."""

    name = "panda_select"
    Config = SelectConfig

    def own(self) -> dict:
        cfg = self.cfg
        task = self.make_task(progress=False)
        ctx = task.contexts(cfg.split)
        saved = task.saved_paths(cfg.paths_file, ctx)
        run = read_metrics(Path(cfg.source).expanduser())
        spec = run.get("config", {}).get("methods", {}).get(cfg.row, {})
        if spec.get("constraint") not in (None, cfg.score_model):
            raise ConfigError(f"{cfg.row} picks by its own energy {spec['constraint']!r}, not score_model "
                              f"{cfg.score_model!r}: this analysis scores by the score model alone")
        model = load_model(score_model_file(cfg), Energy, space=task.space.spec())[0]
        states, valid, grade = (saved[k] for k in ("candidate_states", "candidate_valid", "candidate_grade"))
        B, N, D = states.shape
        rep = ctx[torch.arange(B).repeat_interleave(N)]
        flat = states.reshape(B * N, D).to(ctx.dtype)
        ok = torch.isfinite(flat).all(1)
        some, rows = rep[torch.nonzero(ok).flatten()], torch.arange(B)

        def scores_on(substeps, ends) -> tuple:
            """The score model read on that grid, and its learned scores (B, N) of every candidate."""
            scorer = read_on_grid(model, substeps, ends, f"score_model {cfg.score_model!r}")
            with torch.no_grad():
                return scorer, {k: v.reshape(B, N) for k, v in scores_of(scorer, flat, ok, some).items()}

        def count(scores, rule, free=None) -> int:
            return int(valid[rows, rank(scores, rule, free)].sum())

        with self.timed("score_s"):
            scorer, scores = scores_on(cfg.score_substeps, cfg.score_ends)
            ran = run.get("config", {})                  # the run's own rule and grid: its strict count again
            own = tuple(ran.get("select", ["energy"]))
            _, theirs = scores_on(ran.get("score_substeps"), ran.get("score_ends"))
        for rule in (cfg.select, own):
            check_select(rule, scorer, f"score_model {cfg.score_model!r}")
        rules = {",".join(r): r for r in [tuple(cfg.select), *RULES] if all(n in scores for n in r)}
        grid = {k: getattr(scorer, k, None) for k in ("substeps", "ends")}
        return {"select": {"row": cfg.row, "source": str(cfg.paths_file), "problems": B, "candidates": N, **grid,
                           "rule": list(cfg.select), "strict": count(scores, cfg.select),
                           "verified": count(scores, cfg.select, grade), "any_of_n": int(valid.any(1).sum()),
                           "by_select": {k: {"strict": count(scores, r), "verified": count(scores, r, grade)}
                                         for k, r in rules.items()},
                           "run_rule": list(own), "run_strict": int(saved["valid"].sum()),
                           "same_as_run": count(theirs, own) == int(saved["valid"].sum())}}

    def report(self, rep: Reporter) -> None:
        r = self.metrics["select"]
        rep.section(f"{r['row']}'s {r['candidates']} candidates picked again ({r['source']})", [
            f"select {r['rule']}: strict {r['strict']}/{r['problems']}, verified {r['verified']}; any of "
            f"{r['candidates']} {r['any_of_n']}",
            *(f"- {k}: strict {v['strict']}, verified {v['verified']}" for k, v in r["by_select"].items()),
            f"the score model read at {r['substeps']} configurations a segment ({r['ends']} at the ends); the run's "
            f"own rule and grid pick its strict count again: {r['same_as_run']} ({r['run_strict']})"])


@dataclass
class EnergyTrialsConfig(PandaExperimentConfig):
    per_family: int = 10             # training originals per family (the first n; never a test problem)

    def __post_init__(self):
        super().__post_init__()
        require(self.per_family >= 1, "per_family", ">= 1", self.per_family)


class EnergyTrials(PandaAnalysis):
    """The energy's validation trials: analytic Settling from the straight line on training originals, under the
    energy (``task.energy``) and operator given. This is how ``experiment=panda``'s energy and step were chosen."""

    name = "panda_energy_trials"
    Config = EnergyTrialsConfig

    def own(self) -> dict:
        cfg = self.cfg
        task = self.make_task()
        probs = task.training_problems()
        idx = [i for f in FAMILIES
               for i in [j for j, p in enumerate(probs) if p.family == f and p.copy == 0][:cfg.per_family]]
        ctx = task.context_of("train", idx)
        method = Settling(task.space, task.fixed_components()["straight"], task.analytic_energy(), cfg.operator)
        with self.timed("settle_s"):
            out = method(ctx, method_generator("panda_energy_trials"))
        sc = task.score(out, ctx)
        v = sc["valid"]
        return {"trial": {"valid": int(v.sum()), "n": len(v), "out_of_limits": int((~sc["in_limits"]).sum()),
                          "collision_intensity": float(sc["collision_intensity"].mean()),
                          "per_family": {f: float(v[ctx.family == k].double().mean()) for k, f in enumerate(FAMILIES)}}}

    def report(self, rep: Reporter) -> None:
        r = self.metrics["trial"]
        rep.section("Analytic Settling from the straight line (validation)", [
            f"{r['valid']}/{r['n']} valid; out of limits {r['out_of_limits']}; collision intensity "
            f"{r['collision_intensity']:.3f}; {self.timing['settle_s']:.0f} s; "
            + " ".join(f"{f} {s:.2f}" for f, s in r["per_family"].items())])


@dataclass
class EnergyBenchConfig(PandaExperimentConfig):
    problems: int = 140              # test problems (every other one, up to 175)
    starts: int = 4                  # paths per problem
    repeats: int = 5                 # timed calls of each kind, after one warm-up
    spread: float = 0.1              # the random bends' scale (rad)
    energy: str = "analytic"         # 'analytic' or 'critic' (score_model's checkpoint under models_dir)

    def __post_init__(self):
        super().__post_init__()
        for key in ("problems", "starts", "repeats"):
            require(getattr(self, key) >= 1, key, ">= 1", getattr(self, key))
        require(self.problems <= 175, "problems", "at most 175 (every other of the 350 test problems)", self.problems)
        require(self.spread >= 0, "spread", ">= 0", self.spread)
        require(self.energy in ("analytic", "critic"), "energy", "'analytic' or 'critic'", self.energy)
        if self.energy == "critic":
            score_model_file(self)


def median_seconds(fn, repeats: int) -> float:
    """The median wall time of ``repeats`` calls of ``fn``, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


class EnergyBench(PandaAnalysis):
    """Benchmark: the analytic energy (or with ``energy=critic`` the trained critic) as the settling rows call it,
    with its gradient (each step) and alone (each trial of the line search, and the verdict), on the straight
    line plus smooth random bends of ``spread`` rad (seeded). To compare two versions of the code, run it against
    each (``PYTHONPATH=<other checkout>``) in one session and quote the ratio."""

    name = "panda_energy_bench"
    Config = EnergyBenchConfig

    def own(self) -> dict:
        cfg = self.cfg
        task = self.make_task(progress=False)
        if cfg.energy == "critic":
            energy = load_model(score_model_file(cfg), Energy, space=task.space.spec())[0]
        else:
            energy = task.analytic_energy()
        rows = (torch.arange(cfg.problems) * 2 + 1).repeat_interleave(cfg.starts)
        ctx = task.contexts("test")[rows]
        straight = torch.zeros(len(rows), task.space.dim, dtype=torch.float64)
        state = bent(straight, task.t.waypoints, cfg.spread, np.random.default_rng(0))

        def with_grad():
            s = state.clone().requires_grad_()
            torch.autograd.grad(energy(s, ctx).sum(), s)

        def alone():
            with torch.no_grad():
                energy(state, ctx)

        dense, _ = densify(ctx[:1].path(state[:1]), energy.substeps, energy.ends)
        configs = len(rows) * (dense.shape[1] - 2)                      # the interior configurations it reads
        return {"bench": {"energy": cfg.energy, "paths": len(rows), "configurations": configs,
                          "threads": torch.get_num_threads(),
                          **{k: median_seconds(fn, cfg.repeats) for k, fn in
                             (("energy_and_gradient_s", with_grad), ("energy_alone_s", alone))}}}

    def report(self, rep: Reporter) -> None:
        b, cfg = self.metrics["bench"], self.cfg
        rep.section(f"The {b.get('energy', 'analytic')} energy's speed", [
            f"{b['paths']} paths ({cfg.problems} problems x {cfg.starts}), {b['configurations']} configurations per "
            f"call, {b['threads']} threads", "",
            *(f"- {what}: {b[key]:.3f} s per call, {b['configurations'] / b[key]:,.0f} configurations/s"
              for what, key in (("energy and gradient", "energy_and_gradient_s"),
                                ("energy alone", "energy_alone_s")))])
