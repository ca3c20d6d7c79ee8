"""The decisive learned follow-up (paper section 8) on a real robot: the 7-DoF Franka Panda on the MotionBenchMaker
problems (``settling.tasks.panda``).

``python eval/evaluate.py experiment=panda`` fetches the problems, plans the training demonstrations (RRT-Connect on
the perturbed training problems), trains (or reuses, ``models_dir``) every learned model the methods of ``run``
need, runs every method on the 350 test problems through the one harness, each path judged by PyBullet on the
robot's meshes, and the planner itself as the reference; then the sensitivity to the tie-break and the number of
starts, on a subset, and Lemma 2's delta along the learned Settling rows (``alignment``). Writes ``metrics.json``
(``overall[<method>]``, ``per_family[<family>][<method>]``), ``paths/<method>.pt`` (``problem``: the ids,
``waypoints``: N x W x 7, float64), ``table.md`` and figures.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import List, Optional

import torch

from settling.components import TrainedRunConfig
from settling.errors import require
from settling.experiments import phases
from settling.tasks.panda.rows import best_of_n, evaluate_method, fine_rejudge, per_family, read_on_grid
from settling.experiments.evaluator import TrainedExperiment
from settling.experiments.phases import PHASES
from settling.io import save_tensors, write_json
from settling.logs import get_logger
from settling.methods.base import ComputeSweep, MethodOutput
from settling.methods.multistart import MultiStartSettling, check_select
from settling.tasks.panda import report as panda_report
from settling.reporting.reporter import Reporter
from settling.tasks.panda import plots
from settling.tasks.panda.energy import SphereVerdict
from settling.tasks.panda.planner import plan_many
from settling.tasks.panda.problems import FAMILIES
from settling.tasks.panda.task import PandaConfig, PandaTask

log = get_logger(__name__)
PANDA_PHASES = tuple(p for p in PHASES if p != "success_vs_steps")   # the Panda rows stop at their step cap


@dataclass
class PandaExperimentConfig(TrainedRunConfig):
    task: PandaConfig = field(default_factory=PandaConfig)
    draws: int = 4                   # draws of a stochastic method for the anchors' any-of-N (multi-start: its starts; a method's own `draws` overrides)
    candidates: int = 16             # N, the candidates of every method that draws several (a sampler's draws; a multi-start's starts)
    score_model: str = "prim_critic"  # the learned score a sampler's best-of-N picks by (Settling: its own energy)
    select: List[str] = field(default_factory=lambda: ["energy"])  # the scores every strict pick ranks by, in turn (SCORES)
    score_substeps: Optional[int] = None  # every pick reads its scorer at this many configurations a segment (null: its own)
    score_ends: Optional[int] = None      # ... and this many in the first and last segment (null: its own; 0: substeps)
    reference: bool = True           # plan the test problems with the planner (the reference row)
    split: str = "test"              # evaluate on test (the 350 held-out problems) or validation (held-out training ones)
    sweep_per_family: int = 10       # test problems per family of the sensitivity and compute sweeps
    sigmas: List[float] = field(default_factory=lambda: [0.0, 0.05, 0.1, 0.2])   # tie-break sensitivity
    compute_sweep: ComputeSweep = field(default_factory=lambda: ComputeSweep(small=[]))
    examples: int = 2                # problems rendered per family shown (PNG and GIF)
    alignment_per_family: int = 1    # problems per family for Lemma 2 and the critic-vs-analytic gradients (0: off)
    alignment_every: int = 10        # ... at every this many steps of each learned Settling run
    alignment_starts: int = 4        # ... on this many starts of a multi-start row (each costs a Hessian per step)
    phases: List[str] = field(default_factory=lambda: ["sensitivity", "compute_sweep", "alignment"])  # after the rows

    def __post_init__(self):
        super().__post_init__()
        require(self.device == "cpu", "device", "'cpu' (the judge, the planner and the models' generators run on "
                "the CPU)", self.device)
        for key in ("draws", "candidates", "sweep_per_family"):
            require(getattr(self, key) >= 1, key, ">= 1", getattr(self, key))
        require(self.examples >= 0, "examples", ">= 0", self.examples)
        require(self.alignment_per_family >= 0, "alignment_per_family", ">= 0 (0: off)", self.alignment_per_family)
        require(self.alignment_every >= 1, "alignment_every", ">= 1", self.alignment_every)
        require(self.alignment_starts >= 1, "alignment_starts", ">= 1", self.alignment_starts)
        require(self.split in ("test", "validation"), "split", "test or validation", self.split)
        require(all(s >= 0 for s in self.sigmas), "sigmas", "a list of values >= 0", list(self.sigmas))
        check_select(self.select)
        require(self.score_substeps is None or self.score_substeps >= 1, "score_substeps", ">= 1 or null",
                self.score_substeps)
        require(self.score_ends is None or self.score_ends >= 0, "score_ends", ">= 0 or null", self.score_ends)
        for name in self.run:                    # one rule for every row: the experiment's, never a method's own
            own = (self.methods.get(name) or {}).get("select")
            require(own is None or list(own) == list(self.select), f"methods.{name}.select", "absent or the "
                    f"experiment's select {list(self.select)} (one rule for every row: set `select`)", own)
        bad = [p for p in self.phases if p not in PANDA_PHASES]
        require(not bad, "phases", f"a list of {list(PANDA_PHASES)}", bad)


def reference(task, ctx, cfg) -> tuple[dict, dict, torch.Tensor]:
    """The planner on the test problems: its row (success, seconds per problem), per family, and its paths."""
    probs = [task.problem(ctx, i) for i in range(len(ctx))]
    W = task.t.waypoints
    t0 = time.perf_counter()
    plans = plan_many(probs, task.t.data.planner, waypoints=W, seed=1_000_000, progress=None,
                      judge=task.judge_settings())
    wall = time.perf_counter() - t0
    line = ctx.straight()
    paths = torch.stack([torch.as_tensor(p["path"], dtype=torch.float64) if p["path"] is not None else line[i]
                         for i, p in enumerate(plans)])
    found = torch.tensor([p["path"] is not None for p in plans])
    out = MethodOutput(ctx.state_of(paths), torch.zeros(len(ctx), dtype=torch.bool))
    per_ctx = task.score(out, ctx)
    per_ctx["valid"] = per_ctx["valid"] & found
    row = task.summarise(per_ctx, ctx)
    row["_valid"] = per_ctx["valid"]
    seconds = torch.tensor([p["seconds"] for p in plans], dtype=torch.float64)
    row["seconds_per_problem"] = float(seconds.mean())          # per plan, in its worker process
    row["success_verified"] = row["success"]                     # one plan, no candidates to pick among
    checks = torch.tensor([float(p["checks"]) for p in plans])
    row.update({"found": int(found.sum()), "checks_median": float(checks.median()), "checks_max": float(checks.max()),
                "failures": {"no_plan": sum(p["reason"] == "no_plan" for p in plans),
                             "rejected": sum(p["reason"] == "rejected" for p in plans),
                             "crashed": sum(p["reason"] == "crashed" for p in plans)},
                "tries_mean": float(sum(p["tries"] for p in plans) / max(1, len(plans))),
                "timing": {"wall_s": wall, "seconds_per_problem": {"mean": float(seconds.mean()),
                                                                  "p50": float(seconds.median()),
                                                                  "max": float(seconds.max())}},
                "workers": task.t.data.planner.workers})
    return row, per_family(task, per_ctx, ctx), paths


def sweep_contexts(task, ctx, n: int):
    idx = [i for f in range(len(FAMILIES)) for i in torch.nonzero(ctx.family == f).flatten()[:n].tolist()]
    return ctx[torch.tensor(idx)]


class Panda(TrainedExperiment):
    """The planner's reference row and every method of ``run`` on the split's problems, by one selection rule."""

    name = "panda"
    Config = PandaExperimentConfig

    def prepare(self) -> dict:
        cfg = self.cfg
        with self.timed("training_set_s"):
            self.task = task = PandaTask(cfg.task, dtype=cfg.torch_dtype, progress=cfg.progress)
            data, data_path = task.training_set()
        self.ctx = ctx = task.contexts(cfg.split)
        self.ids = [task.problem(ctx, i).id for i in range(len(ctx))]
        self.comps = self.components(task, models=(cfg.score_model,))
        self.ref = None
        if cfg.reference:         # the planner first: it forks this process per problem, cheaper while it is small
            with self.timed("reference_s"):
                self.ref = reference(task, ctx, cfg)
            log.info("panda: planner: %d/%d (%.0f s)", self.ref[0]["valid"], self.ref[0]["n"], self.timing["reference_s"])
        self.methods = self.train(self.comps)
        if cfg.score_model not in self.comps.trained and any(best_of_n(m, cfg.methods[n], cfg.candidates)
                                                             for n, m in self.methods.items()):
            with self.timed("score_model_s"):     # a sampler's best-of-N picks by it, though no method of run needs it
                self.comps.train([], models=(cfg.score_model,), workers=cfg.train_workers)
        self.apply_select()
        problems = data["problems"]
        return {"training": self.comps.training,
                "training_set": {"path": str(data_path), "problems": len(problems),
                                 "originals": sum(p["copy"] == 0 for p in problems),
                                 "heldout_problems": int(data["heldout"].sum()),
                                 "demonstrations": int(len(data["paths"])), **data["stats"]},
                "data": {"training_problems": len(problems), "originals": sum(p["copy"] == 0 for p in problems),
                         "copies": sum(p["copy"] > 0 for p in problems), "demonstrations": int(len(data["paths"])),
                         "per_family": data["stats"].get("per_family")},
                "split": cfg.split,
                "test": {"problems": len(ctx),
                         "per_family": {f: int((ctx.family == i).sum()) for i, f in enumerate(FAMILIES)}}}

    def apply_select(self) -> None:
        """One rule for every row: each multi-start ranks its settled starts by the experiment's ``select``, its
        scorer read on the experiment's grid (``score_substeps``, ``score_ends``; its phases' picks as well as its
        row's), and every scorer a pick reads (a multi-start's energy, the score model of a best-of-N) offers each of
        its scores and the grid, refused before any row runs (a method's own ``select`` that differs is refused with
        the config)."""
        cfg = self.cfg
        for name, method in self.methods.items():
            if isinstance(method, MultiStartSettling):
                scorer, whose = method.constraint, f"{name}'s energy"
            elif best_of_n(method, cfg.methods[name], cfg.candidates):
                scorer, whose = self.comps.trained[cfg.score_model], f"score_model {cfg.score_model!r}"
            else:
                continue
            rule = check_select(cfg.select, scorer, whose)
            grid = read_on_grid(scorer, cfg.score_substeps, cfg.score_ends, whose)
            if isinstance(method, MultiStartSettling):
                method.select, method.scorer = rule, grid

    def rows(self) -> dict:
        """The reference's row, then each method's, into ``overall`` and ``per_family`` as they come (each one
        written to ``metrics.json`` at once, and its paths to ``paths/<name>.pt``)."""
        cfg, task, ctx = self.cfg, self.task, self.ctx
        (self.out_dir / "paths").mkdir(parents=True, exist_ok=True)
        self.metrics.update({"overall": {}, "per_family": {f: {} for f in FAMILIES}, "labels": self.labels})
        self.examples = {}
        with self.timed("methods_s"):
            if self.ref is not None:
                row, fam, paths = self.ref
                valid = row.pop("_valid")
                row["fine_judge"] = fine_rejudge(task, ctx, paths, valid)
                self.labels["reference"] = "RRT-Connect + simplification (OMPL; the reference, the demonstrator)"
                self.record("reference", row, fam, paths, valid=valid)
            verdict = SphereVerdict(task.analytic_energy(task.t.verdict.substeps), task.t.verdict.clearance)
            for name, method in self.methods.items():
                t1 = time.perf_counter()
                row, fam, paths, saved = evaluate_method(task, ctx, name, method, cfg, self.comps, verdict)
                self.record(name, row, fam, paths, **saved)
                log.info("panda: %s: strict %d/%d, verified %d/%d (%.0f s)", name, row["valid"], row["n"],
                         row["verified"]["valid"], row["n"], time.perf_counter() - t1)
        return {}

    def record(self, name: str, row: dict, fam: dict, paths, **saved) -> None:
        m = self.metrics
        m["overall"][name] = row
        for f, r in fam.items():
            m["per_family"][f][name] = r
        save_tensors({"problem": self.ids, "waypoints": paths, **saved}, self.out_dir / "paths" / f"{name}.pt")
        self.examples[name] = paths
        write_json(self.out_dir / "metrics.json", m)      # provisional: each row as it comes

    def phases(self) -> dict:
        cfg, task, methods = self.cfg, self.task, self.methods
        small = sweep_contexts(task, self.ctx, cfg.sweep_per_family)
        few = sweep_contexts(task, self.ctx, cfg.alignment_per_family) if cfg.alignment_per_family else None
        self.metrics["phase_problems"] = {"sensitivity": len(small), "compute_sweep": len(small),
                                          "alignment": 0 if few is None else len(few)}
        fns = {"sensitivity": lambda: phases.sensitivity(task, methods, small, cfg.sigmas,
                                                         phases.streams(methods, draw=100)),
               "compute_sweep": lambda: phases.compute_sweep(task, methods, small, cfg.compute_sweep,
                                                             phases.streams(methods)),
               "alignment": lambda: {} if few is None else phases.alignment(
                   task, methods, few, phases.streams(methods), every=cfg.alignment_every, starts=cfg.alignment_starts,
                   lipschitz="exact")}
        return fns

    def report(self, rep: Reporter) -> None:
        panda_report.report(rep, self.metrics, self.labels)

    def figures(self, rep: Reporter) -> None:
        m, labels = self.metrics, self.labels
        rep.figure("success_per_family", plots.success_per_family(m, labels))
        if m["compute_sweep"]:
            rep.figure("success_vs_compute", plots.success_vs_compute(m["compute_sweep"], labels))
        if self.cfg.examples:
            plots.render_examples(self.task, self.ctx, self.examples, m, self.out_dir / "figures", self.cfg.examples)

    def headline(self) -> str:
        overall = self.metrics["overall"]
        best = max(self.cfg.run, key=lambda n: overall[n]["success"])
        return (f"success on {len(self.ctx)} {self.cfg.split} problems: " +
                ", ".join(f"{n} {overall[n]['success']:.3f}" for n in overall) + f" (best method: {best})")
