"""The many-mode follow-up (paper section 8) on the slalom task.

``python eval/evaluate.py experiment=slalom`` trains (or reuses, ``models_dir``) every learned model the
listed methods need, then runs all of them through the one harness on the same evaluation contexts
(``eval.n`` per K, seeds disjoint from training), scored by the task's rule, and reports, per method and
K: validity with a Wilson 95% interval, path length relative to the context's shortest valid
demonstration, smoothness, collision intensity, homotopy classes covered over repeated draws, inference
wall time and network / gradient evaluations per context; then the tie-break sensitivity, the compute
sweep (each method over the compute it has a knob for) and the gradient alignment delta of the learned
critic against the analytic energy. The tables are built by ``settling.tasks.slalom.report``.

Methods are config specs (``configs/method/*.yaml``), models are config specs (``configs/model/*.yaml``);
nothing here knows one method or model from another.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import List, Optional

import torch

from settling.components import TrainedRunConfig
from settling.errors import ConfigError, require
from settling.experiments import phases
from settling.experiments.analysis import class_coverage, denoising_diagnosis, multistart_diagnostics
from settling.experiments.evaluator import TrainedExperiment
from settling.experiments.phases import PHASES
from settling.harness import method_generator, run_methods
from settling.logs import get_logger
from settling.methods.base import ComputeSweep
from settling.methods.build import components_needed, draws, trials
from settling.methods.multistart import MultiStartSettling
from settling.tasks.slalom import report as slalom_report
from settling.reporting.figures import validity_vs_k
from settling.reporting.reporter import Reporter
from settling.tasks.slalom import plots
from settling.tasks.slalom.core import check_k
from settling.tasks.slalom.task import SlalomConfig, SlalomTask

log = get_logger(__name__)


@dataclass
class EvalSets:
    """The evaluation contexts: K = k uses seeds first_seed + k * seed_stride + (0 .. n - 1)."""

    ks: List[int] = field(default_factory=lambda: [2, 3, 4, 5, 6, 8, 10])  # the K's methods are evaluated on
    first_seed: int = 0   # the first evaluation seed
    seed_stride: int = 100000   # K = k's seeds start at first_seed + k x seed_stride
    n: int = 500                     # contexts per K
    n_crowded: Optional[int] = 300   # contexts per K for K >= task.crowded_from (null: n)

    def __post_init__(self):
        require(len(self.ks) > 0 and all(isinstance(k, int) and k >= 1 for k in self.ks), "ks",
                "a non-empty list of integers >= 1", list(self.ks))
        require(self.first_seed >= 0, "first_seed", ">= 0", self.first_seed)
        require(self.seed_stride >= self.n, "seed_stride", f">= n = {self.n} (the K's seed ranges must not overlap)",
                self.seed_stride)
        require(self.n >= 1, "n", ">= 1", self.n)
        require(self.n_crowded is None or self.n_crowded >= 1, "n_crowded", "null or >= 1", self.n_crowded)


@dataclass
class SlalomExperimentConfig(TrainedRunConfig):
    task: SlalomConfig = field(default_factory=SlalomConfig)
    eval: EvalSets = field(default_factory=EvalSets)
    draws: int = 4                   # repeated draws per context for the class coverage of stochastic methods (a method's own `draws` overrides)
    sigmas: List[float] = field(default_factory=lambda: [0.0, 0.05, 0.1, 0.2, 0.3])   # tie-break sensitivity
    sensitivity_k: int = 6           # the K of the sensitivity, the compute sweep and the alignment
    examples: int = 4                # contexts drawn in the example figure
    alignment_contexts: int = 64     # paths (contexts x starts) of K = sensitivity_k on which the lemma is checked
    alignment_steps: int = 400       # ... along this many steps of each (the stopping rule off)
    sweep_contexts: int = 200        # contexts of K = sensitivity_k the compute and steps sweeps run on
    steps_sweep: List[int] = field(default_factory=lambda: [12, 25, 50, 100, 200, 400])   # validity against steps
    compute_sweep: ComputeSweep = field(default_factory=ComputeSweep)
    phases: List[str] = field(default_factory=lambda: list(PHASES))   # the phases after the rows, in this order
    denoising_diagnosis: List[str] = field(default_factory=list)   # DDPM methods of run traced along their chain
    denoising_steps: List[int] = field(default_factory=lambda: [10, 50, 200])   # ... at these denoising steps

    def __post_init__(self):
        super().__post_init__()
        require(self.device == "cpu", "device", "'cpu' (the slalom models, samplers and their generators run on the "
                "CPU here; contexts and settling would not all follow a GPU)", self.device)
        for k in self.eval.ks:
            try:
                check_k(self.task, k)
            except ConfigError as err:
                raise ConfigError(f"eval.ks: {err}") from None
        require(self.sensitivity_k in self.eval.ks, "sensitivity_k", f"one of eval.ks {list(self.eval.ks)}",
                self.sensitivity_k)
        for key in ("draws", "examples", "alignment_contexts", "alignment_steps", "sweep_contexts"):
            require(getattr(self, key) >= 1, key, ">= 1", getattr(self, key))
        require(all(s >= 0 for s in self.sigmas), "sigmas", "a list of values >= 0", list(self.sigmas))
        require(len(self.steps_sweep) > 0 and all(isinstance(n, int) and n >= 1 for n in self.steps_sweep),
                "steps_sweep", "a non-empty list of integers >= 1", list(self.steps_sweep))
        bad = [p for p in self.phases if p not in PHASES]
        require(not bad, "phases", f"a list of {list(PHASES)}", bad)
        bad = [n for n in self.denoising_diagnosis if n not in self.run]
        require(not bad, "denoising_diagnosis", f"methods of run {list(self.run)}", bad)
        require(all(isinstance(n, int) and n >= 1 for n in self.denoising_steps), "denoising_steps",
                "a list of integers >= 1", list(self.denoising_steps))



class Slalom(TrainedExperiment):
    """The task, its evaluation sets per K and the methods of ``run`` built on the trained models."""

    name = "slalom"
    Config = SlalomExperimentConfig

    def prepare(self) -> dict:
        cfg = self.cfg
        self.task = SlalomTask(cfg.task, dtype=cfg.torch_dtype, device=cfg.device, progress=cfg.progress)
        self.comps = self.components(self.task)
        with self.timed("training_set_s"):
            data, data_path = self.task.training_set()
        self.methods = self.train(self.comps)
        d = data["demos"]
        return {"training_set": {"path": str(data_path), "contexts": int(len(d["n_demos"])), "demos": int(len(d["states"])),
                                 "demos_per_context": float(d["n_demos"].double().mean())},
                "training": self.comps.training, "notes": slalom_report.notes(cfg)}

    def contexts(self, k: int):
        """The evaluation contexts of K = k, carrying their shortest reference demonstration, and the demos."""
        e = self.cfg.eval
        n = e.n if k < self.cfg.task.crowded_from or e.n_crowded is None else min(e.n, e.n_crowded)
        first = e.first_seed + k * e.seed_stride
        return self.task.evaluation_set(k, range(first, first + n))

    def sweep_contexts(self):
        """The first ``sweep_contexts`` contexts of K = sensitivity_k, where the compute and steps sweeps run."""
        ctx, _ = self.contexts(self.cfg.sensitivity_k)
        return ctx[torch.arange(min(self.cfg.sweep_contexts, len(ctx)))]

    def table(self) -> dict:
        """{name: (label, components, stochastic)}, what the figures read."""
        return {n: (self.labels[n], tuple(components_needed(self.cfg.methods[n])), m.stochastic)
                for n, m in self.methods.items()}

    def rows(self) -> dict:
        self.examples = {}
        with self.timed("rows_s"):
            return {"per_k": {str(k): evaluate_k(self, k, self.examples) for k in self.cfg.eval.ks}}

    def phases(self) -> dict:
        return phases.per_k_phases(self.task, self.methods, self.cfg, lambda: self.contexts(self.cfg.sensitivity_k)[0],
                                   self.sweep_contexts)

    def own(self) -> dict:
        cfg = self.cfg
        if not cfg.denoising_diagnosis:
            return {}
        with self.timed("denoising_s"):
            return {"denoising": denoising_diagnosis(
                self.task, {n: self.methods[n] for n in cfg.denoising_diagnosis}, self.sweep_contexts(),
                cfg.denoising_steps, self.task.training_data("demonstrations")[1],
                phases.streams(self.methods, k=cfg.sensitivity_k))}

    def report(self, rep: Reporter) -> None:
        slalom_report.report(rep, self.metrics, self.labels, self.cfg)

    def figures(self, rep: Reporter) -> None:
        draw(self, self.metrics, self.examples, rep)

    def top(self) -> dict:
        return self.metrics["per_k"][str(max(self.cfg.eval.ks))]["methods"]

    def objective(self):
        """The sweep objective (Hydra multirun): the first multi-start learned Settling of ``run``, else the first
        learned one, at the largest K."""
        top = self.top()
        learned = sorted((n for n in phases.learned_settlers(self.methods) if "n/a" not in top[n]),
                         key=lambda n: (not isinstance(self.methods[n], MultiStartSettling), self.cfg.run.index(n)))
        return top[learned[0]]["success"] if learned else None

    def headline(self) -> str:
        return f"K = {max(self.cfg.eval.ks)}: " + slalom_report.counts(self.top())


def evaluate_k(s: Slalom, k: int, examples: dict) -> dict:
    ctx, demos = s.contexts(k)
    row = {"contexts": len(ctx), "first_seed": int(ctx.seeds[0]), "demo_classes_mean": float(demos["n_demos"].double().mean()),
           "shortest_demo_length_median": float(demos["shortest"].median()), "methods": {}}
    t1 = time.perf_counter()
    rows, raw = run_methods(s.task, s.methods, ctx, generator=lambda name: method_generator(name, k=k))
    for name, r in rows.items():
        r["trials"] = trials(s.cfg.methods[name])
        if "n/a" not in r:
            if "all_paths" in raw[name]["info"]:            # a multi-start method: its starts are its draws
                r["multistart"] = {**multistart_diagnostics(s.task, raw[name], ctx),
                                   "select": list(s.methods[name].select)}
                r["any_of_n"] = r["multistart"]["oracle_success"]
            elif s.methods[name].stochastic and (n_draws := draws(s.cfg.methods[name], s.cfg.draws)) > 1:
                gens = [phases.streams(s.methods, k=k, draw=d)(name) for d in range(1, n_draws)]
                r["coverage"] = class_coverage(s.task, s.methods[name], ctx, gens, raw[name], row["demo_classes_mean"])
                r["any_of_n"] = r["coverage"]["anchors"]["any_of_n"]
            if k == max(s.cfg.eval.ks):
                examples[name] = raw[name]["waypoints"][: s.cfg.examples]
        row["methods"][name] = r
    row["timing"] = {"seconds": time.perf_counter() - t1}
    log.info("slalom: K=%d (%.0f s): %s", k, row["timing"]["seconds"], slalom_report.counts(row["methods"]))
    return row


def draw(s: Slalom, metrics: dict, examples: dict, rep: Reporter) -> None:
    ks = [int(k) for k in metrics["per_k"]]
    table = s.table()
    rep.figure("validity_vs_k", validity_vs_k(ks, metrics["per_k"], table, list(s.cfg.task.train_ks)))
    if metrics["compute_sweep"]:
        rep.figure("validity_vs_compute", plots.pareto(metrics["per_k"][str(s.cfg.sensitivity_k)], metrics["compute_sweep"],
                                                   table, s.cfg.sensitivity_k))
    if (fig := plots.failure_split(metrics["per_k"], table)) is not None:
        rep.figure("failure_split", fig)
    if metrics.get("success_vs_steps"):
        rep.figure("validity_vs_steps", plots.validity_vs_steps(metrics["success_vs_steps"], table, s.cfg.sensitivity_k))
    ctx, _ = s.contexts(max(ks))
    rep.figure("examples", plots.examples(ctx[torch.arange(min(s.cfg.examples, len(ctx)))], examples, table,
                                          k=max(ks), clearance=s.cfg.task.clearance))
