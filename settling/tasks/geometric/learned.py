"""The learned test on the paper's task (sections 6 and 8): the grid {mean, MLP} proposal x {none, analytic,
critic} energy through the one Settling method and operator config, the mode-preserving samplers, the
held-out contexts, the learned sweep, and the gradient alignment delta of Lemma 2.

``python eval/evaluate.py experiment=learned`` trains (or reuses, ``models_dir``; or loads,
``models.<name>.checkpoint=PATH``) every model it needs: the MLP proposal ``mse``, the critic ``critic``
and the samplers' models, at ``train_seed``. The tables are built by ``settling.tasks.geometric.learned_report``.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Dict, List, Optional

import torch

from settling.alignment import AlignmentRecorder, alignment_report
from settling.alignment.terms import descent_lemma, term_alignment
from settling.components import Components
from settling.energies.base import EnergySum, ProposalAnchor
from settling.errors import require
from settling.experiments.evaluator import Experiment
from settling.tasks.geometric.paper import GeometricRunConfig, SweepConfig, baseline_methods, contexts, run_sweep
from settling.harness import method_generator, run_methods
from settling.learning.train import ModelSpec
from settling.methods.build import label
from settling.methods.settling import Settling
from settling.reporting import figures as report_figures
from settling.tasks.geometric import learned_report
from settling.reporting.notes import run_notes
from settling.reporting.reporter import Reporter
from settling.tasks.geometric import plots_learned
from settling.tasks.geometric.core import (CLEARANCE, ENERGY_RADIUS, NOMINAL_CENTRES, RADIUS, clearances, custom_contexts,
                                          make_contexts)
from settling.tasks.geometric.task import GeometricTask

PROPOSALS, ENERGIES = learned_report.PROPOSALS, learned_report.ENERGIES


@dataclass
class HeldoutConfig:
    """Held-out evaluation contexts, never used in training, at a wider jitter."""

    first_seed: int = 1000   # the first held-out context seed
    n: int = 100   # held-out contexts
    jitter: float = 0.20   # their jitter, wider than the evaluation's

    def __post_init__(self):
        require(self.first_seed >= 0, "first_seed", ">= 0", self.first_seed)
        require(self.n >= 1, "n", ">= 1", self.n)


@dataclass
class LearnedConfig(GeometricRunConfig):
    sweep: SweepConfig = field(default_factory=SweepConfig)        # the learned sweep (MLP proposal + critic)
    models: Dict[str, ModelSpec] = field(default_factory=dict)      # mse (the proposal), critic, the samplers' models
    methods: Dict[str, Any] = field(default_factory=dict)           # method specs (configs/method/*.yaml)
    samplers: List[str] = field(default_factory=list)              # the methods run beside the grid
    train_seed: int = 0              # the models' initial weights and batches
    models_dir: Optional[str] = None  # reuse models trained there under the same record (null: <run>/models)
    heldout: HeldoutConfig = field(default_factory=HeldoutConfig)
    alignment_tol: float = 1e-6      # states with |g| <= tol are excluded from delta statistics
    lipschitz_iters: int = 20        # power-iteration steps of the pointwise Lipschitz estimate

    def __post_init__(self):
        super().__post_init__()
        require(self.device == "cpu", "device", "'cpu' (the learned models and their samplers run on the CPU here)",
                self.device)
        require(self.train_seed >= 0, "train_seed", ">= 0", self.train_seed)
        for name in ("mse", "critic"):
            require(name in self.models, "models", "a mapping with the grid's models 'mse' and 'critic'",
                    sorted(self.models))



class Grid:
    """Builds the method for (proposal, energy) with the config's operator, on one state space."""

    def __init__(self, cfg, task, proposal, critic):
        self.op, self.task, self.space = cfg.operator, task, task.space
        self.proposals = {"mean": task.mean_proposal(), "mlp": proposal}
        self.energies = {"none": None, "analytic": task.analytic_energy(), "critic": critic}

    def method(self, proposal: str, energy: str, *, sigma=None, step_hook=None) -> Settling:
        op = self.op if sigma is None else replace(self.op, sigma=sigma)
        if energy == "none":   # the proposal alone: no tie-break, no steps
            op = replace(op, sigma=0.0, steps=0)
        return Settling(self.space, self.proposals[proposal], self.energies[energy], op, step_hook=step_hook)


def proposal_distance(grid: Grid, ctx) -> dict:
    """How far the learned proposal is from the analytic conditional mean, per context."""
    with torch.no_grad():
        mlp = grid.proposals["mlp"](ctx).to(ctx.centres.dtype)
        mean = grid.proposals["mean"](ctx)
    d_state = torch.linalg.vector_norm(mlp - mean, dim=1)
    d_path = (grid.space.decode(mlp) - grid.space.decode(mean)).norm(dim=-1).amax(1)
    return {"state_l2_mean": float(d_state.mean()), "state_l2_max": float(d_state.max()),
            "path_max_abs_mean": float(d_path.mean()), "path_max_abs_max": float(d_path.max())}


def measure_alignment(cfg, grid: Grid, ctx) -> tuple[dict, dict]:
    """Settle mlp + critic with a recorder comparing each step's direction to the analytic gradient."""
    free = grid.space.interior().to(ctx.centres.dtype)
    analytic = EnergySum([grid.energies["analytic"], ProposalAnchor(grid.op.lam_anchor)])
    recorder = AlignmentRecorder(analytic, grid.energies["analytic"], free, grid.op.lr, lipschitz_iters=cfg.lipschitz_iters)
    info = grid.method("mlp", "critic", step_hook=recorder)(ctx).info
    rec = recorder.finish(info["state"], info["context"], tol=cfg.alignment_tol)
    return alignment_report(rec, tol=cfg.alignment_tol), rec


def measure_descended(grid: Grid, ctx) -> dict:
    """The two measurements apart, as on slalom: Lemma 2 on the energy learned Settling descends (critic +
    anchor: delta = 0, eta and L read off each step actually taken, float64), and the critic's gradient
    against the analytic barrier's on colliding, margin and free states along the same runs."""
    m = grid.method("mlp", "critic").variant(record=True)
    out = m(ctx)
    traj, actx = out.info["stats"].trajectory, out.info["context"]
    free = grid.space.interior().double()
    lemma = descent_lemma(m.energy, traj, actx, free=free, clip=m.cfg.clip)
    states = traj.flatten(0, 1)                                                    # ((T+1) B, D)
    rep = actx[torch.arange(traj.shape[1]).repeat(traj.shape[0])]
    clear = clearances(grid.space.decode(states), rep).amin(-1).amin(-1)
    regions = {"colliding": clear < CLEARANCE, "margin": (clear >= CLEARANCE) & (clear < ENERGY_RADIUS - RADIUS),
               "free": clear >= ENERGY_RADIUS - RADIUS, "active": clear < ENERGY_RADIUS - RADIUS}
    by_term = term_alignment({"total": grid.energies["critic"]}, {"total": grid.energies["analytic"]},
                             {"constraint_vs_barrier": ("total", "total")}, states, rep, free, regions)
    return {"lemma": lemma, "by_term": by_term, "paths": int(traj.shape[1]), "steps": int(traj.shape[0] - 1)}


def draw(cfg, grid, ctx, raw, sampler_raw, rec, metrics, rep, labels) -> None:
    show = ctx[torch.arange(min(6, len(ctx)))]
    rep.figure("grid_trajectories", plots_learned.context_grid(
        show, {learned_report.GRID_LABELS[f"{p}.{e}"]: raw[f"{p}.{e}"]["waypoints"][: len(show)]
               for p in PROPOSALS for e in ENERGIES}))
    if sampler_raw:
        rep.figure("sampler_trajectories", plots_learned.context_grid(
            show, {labels[n]: r["waypoints"][: len(show)] for n, r in sampler_raw.items()}))
    nominal = custom_contexts([NOMINAL_CENTRES], dtype=torch.float64)
    rep.figure("landscapes", plots_learned.landscape_slices(
        {f"analytic barrier (lam {cfg.task.lam_obs:g})": grid.energies["analytic"],
         "learned critic": grid.energies["critic"]}, nominal, grid.space))
    rep.figure("alignment_histograms", report_figures.alignment_histograms(rec, metrics["alignment"]))


class Learned(Experiment):
    """The grid and the samplers on the protocol's contexts and the held-out ones, the learned sweep, the alignment."""

    name = "learned"
    Config = LearnedConfig

    def prepare(self) -> dict:
        cfg = self.cfg
        self.task = task = GeometricTask(cfg.task, dtype=cfg.torch_dtype, device=cfg.device)
        task.check_operator(cfg.operator)
        self.comps = comps = Components(task, cfg.operator, cfg.models, cfg.methods,
                                        models_dir=cfg.models_dir or self.out_dir / "models", seed=cfg.train_seed)
        comps.check(cfg.samplers, models=("mse", "critic"))
        with self.timed("training_s"):
            comps.train(cfg.samplers, models=("mse", "critic"))      # the grid's proposal and critic, then the samplers'
        return {"training": comps.training}

    def rows(self) -> dict:
        cfg, task = self.cfg, self.task
        with self.timed("grid_s"):
            self.grid = grid = Grid(cfg, task, self.comps.trained["mse"], self.comps.trained["critic"])
            self.ctx = ctx = contexts(cfg)
            baselines, _ = run_methods(task, baseline_methods(), ctx)
            rows, self.raw = run_methods(task, {f"{p}.{e}": grid.method(p, e) for p in PROPOSALS for e in ENERGIES}, ctx)
            rows = {p: {e: rows[f"{p}.{e}"] for e in ENERGIES} for p in PROPOSALS}
            self.samplers = samplers = self.comps.methods(cfg.samplers)
            self.labels = {n: label(n, cfg.methods[n]) for n in cfg.samplers}
            sampler_rows, self.sampler_raw = run_methods(task, samplers, ctx, generator=method_generator)
        out = {"table": baselines, "grid": rows, "samplers": sampler_rows,
               "proposal_distance_to_conditional_mean": proposal_distance(grid, ctx),
               "notes": run_notes(cfg, learned_report.NOTES)}
        with self.timed("heldout_s"):
            h = cfg.heldout
            held = make_contexts(range(h.first_seed, h.first_seed + h.n), h.jitter, dtype=cfg.torch_dtype,
                                 device=cfg.device)
            out["heldout"] = {"jitter": h.jitter, "first_seed": h.first_seed,
                              **run_methods(task, {k: grid.method(*k.split(".")) for k in
                                                   ("mean.analytic", "mlp.critic", "mlp.none")}, held)[0],
                              "samplers": run_methods(task, samplers, held, generator=method_generator)[0]}
        return out

    def own(self) -> dict:
        cfg, grid, out = self.cfg, self.grid, {}
        if cfg.sweep.enabled:
            with self.timed("sweep_s"):
                out["sweep_learned"] = run_sweep(cfg, lambda sigma: grid.method("mlp", "critic", sigma=sigma))
        with self.timed("alignment_s"):
            out["alignment"], self.rec = measure_alignment(cfg, grid, self.ctx)
            out["descended"] = measure_descended(grid, self.ctx)
        return out

    def report(self, rep: Reporter) -> None:
        cfg, m = self.cfg, self.metrics
        m["labels"] = {**learned_report.GRID_LABELS, **self.labels}
        learned_report.report(rep, m, self.labels, cfg.sweep.enabled)
        learned_report.log_alignment(rep, self.rec, m["alignment"], cfg.alignment_tol)
        critic = cfg.models["critic"].model
        rep.hparams({"critic_margin": critic.get("margin", 1.0), "train_seed": cfg.train_seed},
                    {"hparam/mlp_critic_success": m["grid"]["mlp"]["critic"]["success"],
                     "hparam/delta_cal_median": m["alignment"]["all_steps"]["delta_cal"]["median"] or float("nan")})

    def figures(self, rep: Reporter) -> None:
        draw(self.cfg, self.grid, self.ctx, self.raw, self.sampler_raw, self.rec, self.metrics, rep, self.labels)

    def objective(self) -> float:
        return self.metrics["grid"]["mlp"]["critic"]["success"]

    def headline(self) -> str:
        return learned_report.headline(self.metrics)
