"""The planar arm: ``python eval/evaluate.py experiment=arm``.

Trains (or reuses, ``models_dir``) every model the methods of ``run`` need on the planner's demonstrations, runs
every method on the same evaluation contexts per K (``eval.n`` drawn per K, those the planner solves kept: the
reference), scored by the task's judge, then the shared phases (the tie-break sensitivity, the compute and steps
sweeps, the gradient alignment) at K = ``sensitivity_k``. Nothing here knows one method or model from another.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List

import torch

from settling.components import TrainedRunConfig
from settling.errors import require
from settling.experiments import phases
from settling.experiments.analysis import multistart_diagnostics
from settling.experiments.evaluator import TrainedExperiment
from settling.experiments.phases import PHASES
from settling.harness import method_generator, run_methods
from settling.logs import get_logger
from settling.methods.base import ComputeSweep
from settling.methods.build import trials
from settling.reporting.figures import validity_vs_k
from settling.reporting.phases import alignment_lines
from settling.reporting.reporter import Reporter, fmt
from settling.tasks.arm import plots
from settling.tasks.arm.task import ArmConfig, ArmTask

log = get_logger(__name__)


@dataclass
class ArmEvalSets:
    """The evaluation contexts: K = k draws seeds first_seed + k * seed_stride + (0 .. n - 1)."""

    ks: List[int] = field(default_factory=lambda: [2, 3, 4, 6])   # the K's methods are evaluated on
    first_seed: int = 0              # the first evaluation seed
    seed_stride: int = 100000        # K = k's seeds start at first_seed + k x seed_stride
    n: int = 50                      # contexts drawn per K (the planner's unsolved ones are left out, and counted)

    def __post_init__(self):
        require(len(self.ks) > 0 and all(isinstance(k, int) and k >= 1 for k in self.ks), "ks",
                "a non-empty list of integers >= 1", list(self.ks))
        require(self.n >= 1 and self.seed_stride >= self.n, "n", f"in 1..seed_stride={self.seed_stride}", self.n)


@dataclass
class ArmExperimentConfig(TrainedRunConfig):
    task: ArmConfig = field(default_factory=ArmConfig)
    eval: ArmEvalSets = field(default_factory=ArmEvalSets)
    sigmas: List[float] = field(default_factory=lambda: [0.0, 0.05, 0.2])   # tie-break sensitivity
    sensitivity_k: int = 3           # the K of the sensitivity, the sweeps and the alignment
    sweep_contexts: int = 30         # contexts of K = sensitivity_k the compute and steps sweeps run on
    steps_sweep: List[int] = field(default_factory=lambda: [10, 25, 50, 100])   # validity against settling steps
    compute_sweep: ComputeSweep = field(default_factory=ComputeSweep)
    alignment_contexts: int = 32     # paths on which the lemma is checked ...
    alignment_steps: int = 100       # ... along this many steps of each
    examples: int = 3                # contexts drawn in the example figure
    phases: List[str] = field(default_factory=lambda: list(PHASES))   # the phases after the rows, in this order

    def __post_init__(self):
        super().__post_init__()
        require(self.device == "cpu", "device", "'cpu' (the arm's contexts and models run on the CPU)", self.device)
        bad = [k for k in self.eval.ks if k > self.task.k_max]
        require(not bad, "eval.ks", f"values <= task.k_max = {self.task.k_max}", bad)
        require(self.sensitivity_k in self.eval.ks, "sensitivity_k", f"one of eval.ks {list(self.eval.ks)}",
                self.sensitivity_k)
        for key in ("sweep_contexts", "alignment_contexts", "alignment_steps"):
            require(getattr(self, key) >= 1, key, ">= 1", getattr(self, key))
        bad = [p for p in self.phases if p not in PHASES]
        require(not bad, "phases", f"a list of {list(PHASES)}", bad)


class Arm(TrainedExperiment):
    name = "arm"
    Config = ArmExperimentConfig

    def prepare(self) -> dict:
        cfg = self.cfg
        self.task = ArmTask(cfg.task, dtype=cfg.torch_dtype, progress=cfg.progress)
        self.comps = self.components(self.task)
        with self.timed("training_set_s"):
            data, path = self.task.training_set()
        self.methods = self.train(self.comps)
        n = data["plans"]["n_demos"]
        return {"training_set": {"path": str(path), "contexts": int(len(n)), "solved": int((n > 0).sum()),
                                 "demos": int(n.sum()), "modes_per_solved_context": float(n[n > 0].double().mean())},
                "training": self.comps.training}

    def contexts(self, k: int):
        e = self.cfg.eval
        first = e.first_seed + k * e.seed_stride
        return self.task.evaluation_set(k, range(first, first + e.n))

    def sweep_contexts(self):
        ctx, _ = self.contexts(self.cfg.sensitivity_k)
        return ctx[torch.arange(min(self.cfg.sweep_contexts, len(ctx)))]

    def rows(self) -> dict:
        self.examples = {}
        with self.timed("rows_s"):
            return {"per_k": {str(k): self.evaluate_k(k) for k in self.cfg.eval.ks}}

    def evaluate_k(self, k: int) -> dict:
        ctx, ref = self.contexts(k)
        rows, raw = run_methods(self.task, self.methods, ctx, generator=lambda n: method_generator(n, k=k))
        for name, r in rows.items():
            r["trials"] = trials(self.cfg.methods[name])
            if "all_paths" in raw[name]["info"]:               # a multi-start method: its starts are its draws
                r["multistart"] = multistart_diagnostics(self.task, raw[name], ctx)
                r["any_of_n"] = r["multistart"]["oracle_success"]
            if k == max(self.cfg.eval.ks):
                self.examples[name] = raw[name]["output"].paths[: self.cfg.examples]
        log.info("arm: K=%d: %s", k, counts(rows))
        return {"drawn": ref["drawn"], "contexts": ref["solved"],
                "reference_modes_mean": float(ref["modes"].double().mean()), "methods": rows}

    def phases(self) -> dict:
        return phases.per_k_phases(self.task, self.methods, self.cfg, lambda: self.contexts(self.cfg.sensitivity_k)[0],
                                   self.sweep_contexts)

    def report(self, rep: Reporter) -> None:
        m, labels = self.metrics, self.labels
        for k, row in m["per_k"].items():
            lines = [f"{row['contexts']} of {row['drawn']} contexts drawn are solved by the planner (the reference; "
                     f"{row['reference_modes_mean']:.2f} modes each); the others are left out.", "",
                     "| Method | Valid | Wilson 95% | Any of N | Length (rad, median) | Out of limits | Net evals | "
                     "Grad evals | ms / ctx | Trials |", "|---|---|---|---|---|---|---|---|---|---|"]
            for name, r in row["methods"].items():
                if "n/a" in r:
                    lines.append(f"| {labels[name]} | n/a: {r['n/a']} |" + " |" * 8)
                    continue
                lo, hi = r["wilson95"]
                lines.append(f"| {labels[name]} | {r['valid']}/{r['n']} | [{lo:.3f}, {hi:.3f}] "
                             f"| {fmt(r.get('any_of_n'), '.3f')} | {fmt(r['length_valid']['p50'])} "
                             f"| {r['out_of_limits']} "
                             f"| {r['net_evals_per_context']:.0f} | {r['grad_evals_per_context']:.0f} "
                             f"| {r['timing']['wall_ms_per_context']:.2f} | {r.get('trials') or ''} |")
            rep.section(f"K = {k}", lines)
        for name, a in (m.get("alignment") or {}).items():
            rep.section(f"Lemma 2 and the alignment by term of {labels[name]} (K = {self.cfg.sensitivity_k})",
                        alignment_lines(a))

    def figures(self, rep: Reporter) -> None:
        ks = [int(k) for k in self.metrics["per_k"]]
        rep.figure("validity_vs_k", validity_vs_k(ks, self.metrics["per_k"], {n: (v,) for n, v in self.labels.items()},
                                                  list(self.cfg.task.train_ks)))
        k = max(self.cfg.eval.ks)
        ctx, _ = self.contexts(k)
        rep.figure("examples", plots.examples(ctx[torch.arange(min(self.cfg.examples, len(ctx)))], self.examples,
                                              self.labels, self.cfg.task))

    def headline(self) -> str:
        k = max(self.cfg.eval.ks)
        return f"K = {k}: " + counts(self.metrics["per_k"][str(k)]["methods"])


def counts(rows: dict) -> str:
    return ", ".join(f"{n} n/a" if "n/a" in r else f"{n} {r['valid']}/{r['n']}" for n, r in rows.items())
