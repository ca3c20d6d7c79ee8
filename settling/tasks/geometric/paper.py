"""Evidence I and IV of the paper: Table 2, the 1,200-run sweep, the ablations, the figures.

``Paper`` is the experiment behind ``python eval/evaluate.py experiment=paper``: it runs the
paper's operators and Settling through the one harness on the protocol's contexts; the tables are
built by ``settling.tasks.geometric.paper_report``, the figures by ``settling.tasks.geometric.plots``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import List

import numpy as np
import torch

from settling.errors import require
from settling.experiments.evaluator import Experiment
from settling.harness import ExperimentConfig, run_methods, score
from settling.methods.settling import Settling
from settling.tasks.geometric import paper_report
from settling.reporting.notes import run_notes
from settling.reporting.reporter import FiguresConfig, Reporter
from settling.resources import require_memory
from settling.stats import wilson_interval
from settling.tasks.geometric import plots
from settling.tasks.geometric.baselines import DirectDescent, MeanAggregate, StochasticDenoise
from settling.tasks.geometric.core import (
    NOMINAL_CENTRES,
    clearances,
    conditional_mean_path,
    custom_contexts,
    designated_modes,
    is_valid,
    make_contexts,
    mode_profile,
    path_metrics,
    waypoint_x,
)
from settling.tasks.geometric.task import GeometricConfig, GeometricTask

MAX_SEED = 2 ** 63 - 1
STREAM_OFFSET_MAX = 30000       # the largest method-stream offset (the tie-break, i + 30000)
# Per context, the paper experiment keeps its methods' paths and the denoising baseline's noise stream
# (steps x N x 2 float64, 64 KB at the defaults), which dominates.
BYTES_PER_CONTEXT = 100 * 40 * 2 * 8 + 6 * (120 + 1) * 16 + 6 * 40 * 2 * 8


@dataclass
class ContextsConfig:
    """The evaluation contexts: seeds first_seed .. first_seed + n - 1 (seed i means default_rng(i))."""

    first_seed: int = 0      # context seed i means numpy.random.default_rng(i)
    n: int = 100             # how many contexts
    jitter: float = 0.08     # each obstacle's centre moves up to this far vertically

    def __post_init__(self):
        require(self.n >= 1, "n", ">= 1 (the context set is empty otherwise)", self.n)
        require(self.first_seed >= 0, "first_seed", ">= 0", self.first_seed)
        require(self.first_seed + self.n - 1 + STREAM_OFFSET_MAX <= MAX_SEED, "first_seed",
                f"at most {MAX_SEED - STREAM_OFFSET_MAX - self.n + 1} (its method streams i + 30000 must fit in int64)",
                self.first_seed)
        require(math.isfinite(self.jitter) and 0 <= self.jitter <= 1, "jitter",
                "in [0, 1] (beyond 1 the obstacles leave the band |y| <= 1 the paths live in)", self.jitter)
        require_memory("n", self.n, self.n * BYTES_PER_CONTEXT)


@dataclass
class SweepConfig:
    """The 1,200-run sensitivity sweep: jitter at a fixed sigma, then sigma at a fixed jitter."""

    enabled: bool = True   # run the sweep
    jitters: List[float] = field(default_factory=lambda: [0.0, 0.04, 0.08, 0.12, 0.16, 0.20])   # the jitters of the jitter sweep
    sigmas: List[float] = field(default_factory=lambda: [0.05, 0.10, 0.20, 0.30, 0.40, 0.50])   # the tie-break sigmas of the sigma sweep
    jitter_sigma: float = 0.30   # sigma held fixed during the jitter sweep
    sigma_jitter: float = 0.08   # jitter held fixed during the sigma sweep

    def __post_init__(self):
        require(all(0 <= j <= 1 for j in self.jitters), "jitters", "values in [0, 1]", list(self.jitters))
        require(all(s >= 0 for s in self.sigmas), "sigmas", "values >= 0", list(self.sigmas))


@dataclass
class PaperFigures(FiguresConfig):
    """The paper's figures, and the released settings of the dynamics figure and the ambiguity sweep."""

    animation: bool = True          # settling_animation.gif
    dynamics_lr: float = 0.006      # the dynamics snapshots and the animation (docs/protocol.md)
    dynamics_sigma: float = 0.025   # the dynamics figure's tie-break sigma
    dynamics_seed: int = 42   # its tie-break stream default_rng(seed)
    dynamics_steps: int = 120   # its settling steps
    snapshots: List[int] = field(default_factory=lambda: [0, 10, 30, 60, 120])   # the steps it draws
    ambiguity_n: int = 30           # the ambiguity sweep: alphas in linspace(0, ambiguity_max, ambiguity_n)
    ambiguity_max: float = 0.5   # the largest offset alpha
    ambiguity_steps: int = 100   # settling steps per alpha
    ambiguity_seed: int = 17   # the released diagnostic's one shared stream
    commitment_seeds: int = 100     # context seeds per alpha of the commitment probability
    commit_threshold: float = 0.15  # |y at the middle waypoint| above this counts as committed


@dataclass
class GeometricRunConfig(ExperimentConfig):
    """What the paper task's experiments share (paper, learned, bench): the task, the contexts, the sweep."""

    task: GeometricConfig = field(default_factory=GeometricConfig)
    contexts: ContextsConfig = field(default_factory=ContextsConfig)
    sweep: SweepConfig = field(default_factory=SweepConfig)


@dataclass
class PaperConfig(GeometricRunConfig):
    ablations: bool = True           # the ablations of Evidence IV
    figures: PaperFigures = field(default_factory=PaperFigures)


def paper_task(cfg) -> GeometricTask:
    return GeometricTask(cfg.task, dtype=cfg.torch_dtype, device=cfg.device)


def contexts(cfg, *, jitter=None, n=None):
    n = cfg.contexts.n if n is None else n
    return make_contexts(range(cfg.contexts.first_seed, cfg.contexts.first_seed + n),
                         cfg.contexts.jitter if jitter is None else jitter, dtype=cfg.torch_dtype, device=cfg.device)


def settling_method(cfg, task, *, steps=None, lr=None, sigma=None, record=False) -> Settling:
    """The analytic Settling operator of the config, with optional overrides for diagnostics."""
    overrides = {k: v for k, v in dict(steps=steps, lr=lr, sigma=sigma).items() if v is not None}
    return Settling(task.space, task.mean_proposal(), task.analytic_energy(), replace(cfg.operator, **overrides),
                    record=record)


def baseline_methods() -> dict:
    """The paper's comparison operators with their released constants."""
    return {"mean": MeanAggregate(), "denoise": StochasticDenoise(), "descent": DirectDescent(),
            "descent_exact": DirectDescent(exact=True)}


def table_methods(cfg, task) -> dict:
    return {**baseline_methods(), "settling": settling_method(cfg, task)}


def nominal_centre_clearance(waypoints, ctx) -> float:
    nominal = custom_contexts(np.tile(np.asarray(NOMINAL_CENTRES), (len(ctx), 1, 1)),
                              dtype=waypoints.dtype, device=waypoints.device)
    return float(clearances(waypoints, nominal).flatten(1).amin(1).mean())


def run_sweep(cfg, method_for_sigma) -> list:
    """The 1,200-run sweep: jitter at fixed sigma, sigma at fixed jitter; each point one batch of the
    method ``method_for_sigma(sigma)`` builds."""
    rows = []
    for kind, values in (("jitter", cfg.sweep.jitters), ("sigma", cfg.sweep.sigmas)):
        for v in values:
            jitter = v if kind == "jitter" else cfg.sweep.sigma_jitter
            sigma = cfg.sweep.jitter_sigma if kind == "jitter" else v
            ctx = contexts(cfg, jitter=jitter)
            out = method_for_sigma(sigma)(ctx)
            m = path_metrics(out.paths, ctx, out.diverged)
            clr = m["clearance"].cpu().numpy()
            rows.append({"sweep": kind, "jitter": float(jitter), "sigma": float(sigma),
                         "valid": int(m["success"].sum()), "n": len(ctx),
                         "clearance_median": float(np.median(clr)),
                         "clearance_q05": float(np.percentile(clr, 5)),
                         "failed_seeds": [int(s) for s in ctx.seeds[~m["success"].cpu()]]})
    return rows


def run_ablations(cfg, task) -> dict:
    ctx = contexts(cfg)
    frozen = score(task, settling_method(cfg, task, steps=0), ctx)
    # The exactly symmetric context: nominal obstacles, proposal exactly at the saddle, no tie-break.
    sym = custom_contexts([NOMINAL_CENTRES], dtype=ctx.centres.dtype, device=cfg.device)
    out = settling_method(cfg, task, sigma=0.0)(sym)
    no_tb = task.summarise(task.score(out, sym), sym)
    no_tb["final_grad_norm"] = float(out.info["stats"].final_grad_norm[0])
    no_tb["max_abs_height"] = float(out.info["state"].abs().max())
    # sigma = 0 on the jittered contexts: the jitter itself breaks the symmetry.
    sigma0 = score(task, settling_method(cfg, task, sigma=0.0), ctx)
    return {"frozen": frozen, "no_tie_break": no_tb, "sigma0_jittered": sigma0}


class AmbiguityMean(torch.nn.Module):
    """Conditional mean of the ambiguity sweep's modes, (0.72 + a) b(x) and -(0.72 - a) b(x): a b(x),
    with a read from the context (both centres sit at y = a)."""

    def __init__(self, space):
        super().__init__()
        self.space = space

    def forward(self, ctx):
        alpha = ctx.centres[:, 0, 1]                                                          # (B,)
        x = torch.as_tensor(waypoint_x(self.space.n_waypoints), dtype=alpha.dtype, device=alpha.device)
        b = torch.as_tensor(mode_profile(x.cpu().numpy()), dtype=alpha.dtype, device=alpha.device)
        wp = torch.stack((x.expand(len(ctx), -1), alpha[:, None] * b), dim=-1)                # (B, N, 2)
        return self.space.encode(wp)


def ambiguity_sweep(cfg) -> dict:
    """Both centres move to y = +alpha; modes 0.72 +/- alpha; proposal = their mean (in state space).

    ``single_run``: the released diagnostic, one shared default_rng(seed) across alphas (binary).
    ``probability``: the same question over ``commitment_seeds`` context seeds per alpha, with
    Wilson intervals, using each seed's tie-break stream.
    """
    f, task = cfg.figures, paper_task(cfg)
    alphas = np.linspace(0.0, f.ambiguity_max, f.ambiguity_n)
    dtype = cfg.torch_dtype
    method = settling_method(cfg, task, steps=f.ambiguity_steps)
    space = method.space
    method.proposal = AmbiguityMean(space)
    interior = space.interior()
    centres = np.array([[[-0.4, a], [0.4, a]] for a in alphas])
    ctx = custom_contexts(centres, dtype=dtype, device=cfg.device)
    means = np.stack([conditional_mean_path(40, 0.72 + a, 0.72 - a) for a in alphas])       # (A, N, 2)
    mean_wp = torch.as_tensor(means, dtype=dtype, device=cfg.device)

    rng = np.random.default_rng(f.ambiguity_seed)
    eps = np.zeros((len(alphas), space.dim))
    for a in range(len(alphas)):
        eps[a, interior.numpy()] = rng.normal(0.0, cfg.operator.sigma, int(interior.sum()))
    wp = method(ctx, tie_break=torch.as_tensor(eps, dtype=dtype, device=cfg.device)).paths
    mid = wp.shape[1] // 2
    committed = (wp[:, mid, 1].abs() > f.commit_threshold).cpu()
    single = {"alpha": alphas.tolist(), "mean_valid": is_valid(mean_wp, ctx).cpu().tolist(),
              "settling_valid": is_valid(wp, ctx).cpu().tolist(), "committed": committed.tolist(),
              "settled_y_mid": wp[:, mid, 1].cpu().tolist()}

    S = f.commitment_seeds
    rep = custom_contexts(np.repeat(centres, S, axis=0), seeds=np.tile(np.arange(S), len(alphas)),
                          dtype=dtype, device=cfg.device)                                      # seeds 0..S-1 per alpha
    wp_r = method(rep).paths
    com = (wp_r[:, mid, 1].abs() > f.commit_threshold).reshape(len(alphas), S).cpu()
    up = (wp_r[:, mid, 1] > f.commit_threshold).reshape(len(alphas), S).cpu()
    val = is_valid(wp_r, rep).reshape(len(alphas), S).cpu()
    prob = []
    for a in range(len(alphas)):
        k = int(com[a].sum())
        lo, hi = wilson_interval(k, S)
        prob.append({"alpha": float(alphas[a]), "committed": k, "upper": int(up[a].sum()), "valid": int(val[a].sum()),
                     "n": S, "p": k / S, "wilson_lo": lo, "wilson_hi": hi})
    return {"single_run": single, "probability": prob}


def dynamics_run(cfg):
    """The released dynamics figure: nominal context, lr 0.006, sigma 0.025, default_rng(42)."""
    f = cfg.figures
    method = settling_method(cfg, paper_task(cfg), steps=f.dynamics_steps, lr=f.dynamics_lr, sigma=f.dynamics_sigma,
                             record=True)
    ctx = custom_contexts([NOMINAL_CENTRES], dtype=torch.float64, device=cfg.device)
    interior = method.space.interior()
    eps = torch.zeros(1, method.space.dim, dtype=torch.float64, device=cfg.device)
    eps[0, interior] = torch.as_tensor(np.random.default_rng(f.dynamics_seed).normal(0.0, f.dynamics_sigma,
                                                                                   int(interior.sum())))
    stats = method(ctx, tie_break=eps).info["stats"]
    traj = method.space.decode(stats.trajectory[:, 0])                                        # (K+1, N, 2)
    return ctx, traj, stats


def figures(cfg, task, metrics: dict, rep: Reporter, out_dir: Path) -> None:
    """Every figure of the paper on the nominal context, the sweeps and the ambiguity sweep."""
    metrics["ambiguity"] = ambiguity_sweep(cfg)
    nominal = custom_contexts([NOMINAL_CENTRES], dtype=torch.float64, device=cfg.device)
    runs = {name: m(nominal) for name, m in table_methods(cfg, task).items() if name != "descent_exact"}
    labels = paper_report.PAPER_TABLE
    dyn_ctx, traj, _ = dynamics_run(cfg)
    figs = {
        "environment": plots.environment(nominal, designated_modes()),
        "mean_collapse": plots.mean_collapse(nominal, designated_modes(), conditional_mean_path()),
        "operators": plots.operator_comparison(nominal, {k: v.paths[0].cpu() for k, v in runs.items()},
                                               {k: labels[k]["label"] for k in runs}),
        "dynamics": plots.dynamics_snapshots(dyn_ctx, traj, list(cfg.figures.snapshots),
                                             lr=cfg.figures.dynamics_lr, sigma=cfg.figures.dynamics_sigma),
        "robustness": plots.robustness_sweeps(metrics["sweep"]) if cfg.sweep.enabled else None,
        "energy_convergence": plots.energy_convergence({labels[k]["label"]: v.info.get("energy") for k, v in runs.items()}),
        "ambiguity": plots.ambiguity_paper(metrics["ambiguity"]["single_run"]),
        "commitment_probability": plots.commitment_probability(metrics["ambiguity"]["probability"]),
        "landscape": plots.reduced_landscape(),
    }
    for name, fig in figs.items():
        if fig is not None:
            rep.figure(name, fig)
    if cfg.figures.animation:
        plots.settling_animation(dyn_ctx, traj, out_dir / "settling_animation.gif")
        rep.saved_file("settling_animation")


class Paper(Experiment):
    """Table 2 on the protocol's contexts, then the 1,200-run sweep and the ablations; the figures."""

    name = "paper"
    Config = PaperConfig

    def rows(self) -> dict:
        cfg = self.cfg
        self.task = task = paper_task(cfg)
        task.check_operator(cfg.operator)
        with self.timed("table_s"):
            ctx = contexts(cfg)
            table, raw = run_methods(task, table_methods(cfg, task), ctx)
            for name, row in table.items():
                row["clearance_nominal_centres"] = nominal_centre_clearance(raw[name]["waypoints"], ctx)
        self.timing["methods_s"] = {name: r["seconds"] for name, r in raw.items()}
        s = raw["settling"]["info"]["stats"]
        table["settling"]["converged"] = None if s is None else int(s.converged.sum())   # None: operator.steps=0
        return {"table": table, "notes": run_notes(cfg, paper_report.NOTES)}

    def own(self) -> dict:
        cfg, task, out = self.cfg, self.task, {}
        if cfg.sweep.enabled:
            with self.timed("sweep_s"):
                out["sweep"] = run_sweep(cfg, lambda sigma: settling_method(cfg, task, sigma=sigma))
        if cfg.ablations:
            with self.timed("ablations_s"):
                out["ablations"] = run_ablations(cfg, task)
        return out

    def report(self, rep: Reporter) -> None:
        paper_report.report(rep, self.metrics)
        rep.hparams({"operator/" + k: v for k, v in vars(self.cfg.operator).items() if v is not None},
                    {"hparam/settling_success": self.metrics["table"]["settling"]["success"]})

    def figures(self, rep: Reporter) -> None:
        figures(self.cfg, self.task, self.metrics, rep, self.out_dir)

    def headline(self) -> str:
        return paper_report.headline(self.metrics)
