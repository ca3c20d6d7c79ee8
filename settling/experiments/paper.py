"""Evidence I and IV of the paper: Table 2, the 1,200-run sweep, the ablations, the figures.

``run(cfg, out_dir)`` is the runner behind ``python eval/evaluate.py experiment=paper``.
"""
from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from settling import plots
from settling.harness import contexts_from_cfg, run_methods, score, task_from_cfg, torch_dtype
from settling.methods.baselines import DirectDescent, MeanAggregate, StochasticDenoise
from settling.methods.settling import Settling, operator_config
from settling.reporting import Reporter
from settling.stats import wilson_interval
from settling.tasks.geometric import (
    NOMINAL_CENTRES,
    PAPER_SWEEP,
    PAPER_TABLE,
    clearances,
    conditional_mean_path,
    custom_contexts,
    designated_modes,
    is_valid,
    mode_profile,
    path_metrics,
    waypoint_x,
)

# The config blocks this experiment reads: metrics.json records these (and the common keys) only.
CONFIG_BLOCKS = ("contexts", "operator", "sweep", "ablations", "figures")


NOTES = {
    "clearance": (
        "The paper's clearance column is reproduced when each method's path is measured against the "
        "NOMINAL obstacle centres (-0.4, 0) and (0.4, 0) instead of the jittered ones it was evaluated on: "
        "that gives -0.2346, 0.0452, -0.1778 and 0.0277 against the printed -0.235, 0.045, -0.178 and 0.027 "
        "(the last rounds to 0.028, not 0.027). The success counts, which use the jittered centres, match "
        "exactly, so the released metric code most likely reads the nominal centres. We report clearance "
        "against the contexts' own (jittered) centres, the quantity the paper defines, as `clearance`, and "
        "the nominal-centre variant as `clearance_nominal_centres`."),
    "clearance_q05": (
        "The paper says the 5th-percentile clearance of the jitter sweep stays above 0.0347. We measure "
        "0.0400, 0.0389, 0.0364, 0.0370, 0.0350 and 0.0342 for jitter 0 .. 0.20: the claim holds up to jitter "
        "0.16 and fails at 0.20 by 0.0005, with every numpy percentile method (0.0339 .. 0.0342). "
        "The median (about 0.0495) matches."),
    "descent_exact": (
        "Direct descent with the exact smoothness gradient instead of the released shifted stencil; "
        "the released protocol (docs/protocol.md) states 5/100 and roughness 0.0007 for it."),
    "clip": (
        "The operator clips each context's gradient to global norm 2.0 (the released protocol); the paper's "
        "Algorithm 1 has no clip. operator.clip=null restores it: Settling 99/100 (the failure is seed 0, not 25), "
        "smoothness 0.00317 (vs 0.00092), clearance 0.049; jitter sweep 100/100/99/100/100/99 (paper "
        "100/100/99/99/97/98), sigma sweep 99/100/100/99/100/100 (paper 100/100/100/99/94/94); the jitter "
        "sweep's 5th-percentile clearance falls to 0.030-0.035 (0.034-0.040 with the clip)."),
    "anchor_to": (
        "The anchor pulls toward the tie-broken start pi(c) + eps (released code, operator.anchor_to=init); "
        "the paper's E_total anchors to pi(c). operator.anchor_to=proposal: Settling 99/100 (seed 25), "
        "smoothness 0.00084, clearance 0.048; jitter sweep unchanged (100/100/99/99/97/98); sigma sweep "
        "100/100/100/99/93/90 against the paper's 100/100/100/99/94/94 (in addition to the default's "
        "failures, seed 23 fails at sigma 0.4, and seeds 20, 23, 37 and 42 at sigma 0.5)."),
    "tie_break_where": (
        "The released code adds the tie-break eps to every context; the paper adds it only where the initial "
        "state sits at an exactly symmetric saddle. operator.tie_break_where=symmetric applies eps only to "
        "contexts whose proposal is a stationary point of the constraint energy, |grad E(pi(c))| < "
        "operator.tie_break_tol (1e-6; pinned coordinates excluded). On the paper's task that is exactly the "
        "contexts with both obstacles at y = 0 (every context at jitter 0); at jitter >= 0.04 the smallest "
        "|grad E(pi(c))| over the 100 seeds is 17 to 69, so any tolerance below that gives the same result. "
        "Effect: Settling 100/100, smoothness 0.000035, clearance 0.0496; jitter sweep 100 at every point; the "
        "sigma sweep is 100 at every point, since at jitter 0.08 no context gets eps and sigma has no effect. "
        "The paper's sigma sweep (94/100 at sigma 0.4 and 0.5) therefore only exists under the released "
        "every-context rule. With all three paper forms together (clip=null, anchor_to=proposal, "
        "tie_break_where=symmetric): 100/100, smoothness 0.00447; jitter sweep 99 (seed 73)/100/100/100/100/100, "
        "sigma sweep 100 everywhere."),
}


def settling_method(cfg, *, steps=None, lr=None, sigma=None, record=False):
    """The analytic Settling operator of the config, with optional overrides for diagnostics."""
    overrides = {k: v for k, v in dict(steps=steps, lr=lr, sigma=sigma).items() if v is not None}
    op = replace(operator_config(cfg), **overrides)
    task = task_from_cfg(cfg, op.state)
    return Settling(task.space, task.mean_proposal(), task.analytic_energy(op), op, record=record)


def baseline_methods() -> dict:
    """The paper's comparison operators with their released constants."""
    return {"mean": MeanAggregate(), "denoise": StochasticDenoise(), "descent": DirectDescent(),
            "descent_exact": DirectDescent(exact=True)}


def table_methods(cfg) -> dict:
    return {**baseline_methods(), "settling": settling_method(cfg)}


def nominal_centre_clearance(waypoints, ctx) -> float:
    nominal = custom_contexts(np.tile(np.asarray(NOMINAL_CENTRES), (len(ctx), 1, 1)),
                              dtype=waypoints.dtype, device=waypoints.device)
    return float(clearances(waypoints, nominal).flatten(1).amin(1).mean())


def run_sweep(cfg, method_for_sigma=None) -> list:
    """The 1,200-run sweep: jitter at fixed sigma, sigma at fixed jitter; each point one batch.

    ``method_for_sigma(sigma)`` builds the method to sweep (default: the analytic Settling).
    """
    method_for_sigma = method_for_sigma or (lambda sigma: settling_method(cfg, sigma=sigma))
    rows = []
    for kind, values in (("jitter", cfg.sweep.jitters), ("sigma", cfg.sweep.sigmas)):
        for v in values:
            jitter = v if kind == "jitter" else cfg.sweep.sigma_jitter
            sigma = cfg.sweep.jitter_sigma if kind == "jitter" else v
            ctx = contexts_from_cfg(cfg, jitter=jitter)
            out = method_for_sigma(sigma)(ctx)
            m = path_metrics(out.paths, ctx, out.diverged)
            clr = m["clearance"].cpu().numpy()
            rows.append({"sweep": kind, "jitter": float(jitter), "sigma": float(sigma),
                         "successes": int(m["success"].sum()), "n": len(ctx),
                         "clearance_median": float(np.median(clr)),
                         "clearance_q05": float(np.percentile(clr, 5)),
                         "failed_seeds": [int(s) for s in ctx.seeds[~m["success"].cpu()]]})
    return rows


def run_ablations(cfg) -> dict:
    ctx = contexts_from_cfg(cfg)
    task = task_from_cfg(cfg)
    frozen = score(task, settling_method(cfg, steps=0), ctx)
    # The exactly symmetric context: nominal obstacles, proposal exactly at the saddle, no tie-break.
    sym = custom_contexts([NOMINAL_CENTRES], dtype=ctx.centres.dtype, device=cfg.device)
    out = settling_method(cfg, sigma=0.0)(sym)
    no_tb = task.summarise(task.score(out, sym), sym)
    no_tb["final_grad_norm"] = float(out.info["stats"].final_grad_norm[0])
    no_tb["max_abs_height"] = float(out.info["state"].abs().max())
    # sigma = 0 on the jittered contexts: the jitter itself breaks the symmetry.
    sigma0 = score(task, settling_method(cfg, sigma=0.0), ctx)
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
    f = cfg.figures
    alphas = np.linspace(0.0, f.ambiguity_max, f.ambiguity_n)
    dtype = torch_dtype(cfg.dtype)
    method = settling_method(cfg, steps=f.ambiguity_steps)
    space = method.space
    method.proposal = AmbiguityMean(space)
    interior = ~space.pin((-1.0, 0.0), (1.0, 0.0)).mask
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
    method = settling_method(cfg, steps=f.dynamics_steps, lr=f.dynamics_lr, sigma=f.dynamics_sigma, record=True)
    ctx = custom_contexts([NOMINAL_CENTRES], dtype=torch.float64, device=cfg.device)
    interior = ~method.space.pin(ctx.start, ctx.goal).mask
    eps = torch.zeros(1, method.space.dim, dtype=torch.float64, device=cfg.device)
    eps[0, interior] = torch.as_tensor(np.random.default_rng(f.dynamics_seed).normal(0.0, f.dynamics_sigma,
                                                                                   int(interior.sum())))
    stats = method(ctx, tie_break=eps).info["stats"]
    traj = method.space.decode(stats.trajectory[:, 0])                                        # (K+1, N, 2)
    return ctx, traj, stats


def run(cfg, out_dir: Path) -> dict:
    timing = {}
    t0 = time.perf_counter()
    ctx = contexts_from_cfg(cfg)
    table, raw = run_methods(task_from_cfg(cfg), table_methods(cfg), ctx)
    for name, row in table.items():
        row["clearance_nominal_centres"] = nominal_centre_clearance(raw[name]["waypoints"], ctx)
    timing["table_s"] = time.perf_counter() - t0
    timing["methods_s"] = {name: r["seconds"] for name, r in raw.items()}
    s = raw["settling"]["info"]["stats"]
    table["settling"]["converged"] = None if s is None else int(s.converged.sum())   # None: operator.steps=0

    metrics = {"experiment": "paper", "table": table, "timing": timing, "notes": NOTES}
    if cfg.sweep.enabled:
        t0 = time.perf_counter()
        metrics["sweep"] = run_sweep(cfg)
        timing["sweep_s"] = time.perf_counter() - t0
    if cfg.ablations:
        t0 = time.perf_counter()
        metrics["ablations"] = run_ablations(cfg)
        timing["ablations_s"] = time.perf_counter() - t0

    reporter = Reporter(out_dir, cfg)
    rows = [(PAPER_TABLE[k]["label"], table[k], PAPER_TABLE[k]) for k in PAPER_TABLE]
    reporter.table("Table 2 (Evidence I)", rows)
    if cfg.sweep.enabled:
        reporter.sweep(metrics["sweep"], PAPER_SWEEP)
    if cfg.ablations:
        reporter.ablations(metrics["ablations"])
    reporter.scalars("table", {k: {f: v[f] for f in ("success_rate", "smoothness", "clearance")} for k, v in table.items()})

    if cfg.figures.enabled:
        t0 = time.perf_counter()
        metrics["ambiguity"] = ambiguity_sweep(cfg)
        nominal = custom_contexts([NOMINAL_CENTRES], dtype=torch.float64, device=cfg.device)
        nominal_runs = {name: m(nominal) for name, m in table_methods(cfg).items() if name != "descent_exact"}
        dyn_ctx, traj, dyn_stats = dynamics_run(cfg)
        figs = {
            "environment": plots.environment(nominal, designated_modes()),
            "mean_collapse": plots.mean_collapse(nominal, designated_modes(), conditional_mean_path()),
            "operators": plots.operator_comparison(nominal, {k: v.paths[0].cpu() for k, v in nominal_runs.items()},
                                                   {k: PAPER_TABLE[k]["label"] for k in nominal_runs}),
            "dynamics": plots.dynamics_snapshots(dyn_ctx, traj, list(cfg.figures.snapshots),
                                                 lr=cfg.figures.dynamics_lr, sigma=cfg.figures.dynamics_sigma),
            "robustness": plots.robustness_sweeps(metrics["sweep"]) if cfg.sweep.enabled else None,
            "energy_convergence": plots.energy_convergence(
                {PAPER_TABLE[k]["label"]: v.info.get("energy") for k, v in nominal_runs.items()}),
            "ambiguity": plots.ambiguity_paper(metrics["ambiguity"]["single_run"]),
            "commitment_probability": plots.commitment_probability(metrics["ambiguity"]["probability"]),
            "landscape": plots.reduced_landscape(),
        }
        for name, fig in figs.items():
            if fig is not None:
                reporter.figure(name, fig)
        if cfg.figures.animation:
            plots.settling_animation(dyn_ctx, traj, out_dir / "settling_animation.gif")
            reporter.saved_file("settling_animation")
        timing["figures_s"] = time.perf_counter() - t0
    reporter.hparams({"operator/" + k: v for k, v in cfg.operator.items() if v is not None},
                     {"hparam/settling_success": table["settling"]["success_rate"]})
    reporter.close()
    t = metrics["table"]
    metrics["headline"] = ", ".join(f"{PAPER_TABLE[k]['label']} {t[k]['successes']}/{t[k]['n']}" for k in PAPER_TABLE)
    return metrics
