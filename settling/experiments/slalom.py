"""The decisive learned follow-up (paper section 8) on the many-mode slalom task.

``python eval/evaluate.py experiment=slalom`` trains (or reuses, ``slalom.models_dir``) every
learned method, then runs all of them on the same evaluation contexts (``eval_n`` per K, seeds
disjoint from training) through the same validity rule, and reports, per method and K:
validity with a Wilson 95% interval, path length relative to the context's shortest valid
demonstration, smoothness, homotopy classes covered over repeated draws, inference wall time and
network / gradient evaluations per context; then the tie-break sensitivity, a compute sweep of the
settling steps, and the gradient alignment delta of the critic against the analytic energy.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from settling.alignment import AlignmentRecorder, alignment_report
from settling.energies.analytic import EnergySum, ProposalAnchor, Tension
from settling.envs.slalom import (analytic_energy, check_task_config, homotopy_class, is_valid, path_length,
                                  smoothness, task_space)
from settling.harness import ConfigError, require, wilson_interval
from settling.methods import OperatorConfig, Settling
from settling.reporting import Reporter
from settling.slalom.data import evaluation_set, training_set
from settling.slalom.train import load_or_train

METHODS = {
    # name: (label, models it needs, stochastic over draws)
    "mse": ("MSE proposal alone", ("mse",), False),
    "mdn_best": ("MDN, best component", ("mdn",), False),
    "mdn_sample": ("MDN, sample", ("mdn",), True),
    "ddpm": ("DDPM", ("ddpm",), True),
    "ibc": ("IBC", ("ibc",), True),
    "settle_mse_critic": ("learned Settling (MSE + critic)", ("mse", "critic"), True),
    "settle_mdn_critic": ("learned Settling (MDN init + critic)", ("mdn", "critic"), True),
    "settle_mse_analytic": ("analytic Settling (MSE + analytic energy)", ("mse",), True),
}


@dataclass
class Output:
    states: torch.Tensor      # (B, D) float64
    net_evals: float          # network evaluations per context (a gradient evaluation counts as one)
    grad_evals: float         # energy-gradient evaluations per context (learned or analytic)
    info: dict


def check_slalom_config(s) -> None:
    check_task_config(s.task)
    require(len(s.ks) > 0 and all(1 <= k <= s.task.k_max for k in s.ks), "slalom.ks", f"values in 1..k_max={s.task.k_max}", list(s.ks))
    require(s.eval_n >= 1, "slalom.eval_n", ">= 1", s.eval_n)
    require(s.train_contexts >= 1, "slalom.train_contexts", ">= 1", s.train_contexts)
    require(s.heldout_contexts >= 1, "slalom.heldout_contexts", ">= 1", s.heldout_contexts)
    require(s.draws >= 1, "slalom.draws", ">= 1", s.draws)
    unknown = [m for m in s.run if m not in METHODS]
    require(not unknown, "slalom.run", f"a list of {sorted(METHODS)}", list(s.run))
    require(s.sensitivity_k in s.ks, "slalom.sensitivity_k", f"one of slalom.ks {list(s.ks)}", s.sensitivity_k)
    require(s.settle.steps >= 1 and s.settle.lr > 0, "slalom.settle", "steps >= 1 and lr > 0",
            {"steps": s.settle.steps, "lr": s.settle.lr})
    require(s.methods.ibc.inference in ("langevin", "dfo"), "slalom.methods.ibc.inference", "'langevin' or 'dfo'",
            s.methods.ibc.inference)


class Methods:
    """Builds every method of ``slalom.run`` on the trained models; ``__call__(name, ctx, draw)``."""

    def __init__(self, s, models: dict):
        self.s, self.models = s, models
        self.space = task_space(s.task)
        self.analytic = analytic_energy(self.space, s.planner)
        self.interior = (~self.space.pin((-1.0, 0.0), (1.0, 0.0)).mask).double()

    def generator(self, name: str, k: int, draw: int) -> torch.Generator:
        """Every stochastic choice of (method, K, draw) comes from its own seeded generator."""
        tag = sorted(METHODS).index(name)
        return torch.Generator().manual_seed(1_000_003 * draw + 1009 * k + tag)

    def constraint(self, which: str, lam_len: float):
        if which == "analytic":
            return self.analytic
        critic = self.models["critic"]
        return critic if lam_len == 0 else EnergySum([critic, Tension(self.space, lam_len)])

    def settle(self, proposal, which, ctx, gen, *, sigma=None, steps=None, step_hook=None) -> Output:
        st = self.s.settle
        sigma = st.sigma if sigma is None else sigma
        op = OperatorConfig(state=self.s.task.state, steps=st.steps if steps is None else steps,
                            lr=st.critic_lr if which == "critic" else st.lr, sigma=sigma,
                            clip=st.clip, lam_anchor=st.lam_anchor, anchor_to="proposal")
        lam_len = st.lam_len if which == "critic" else 0.0
        method = Settling(self.space, proposal, self.constraint(which, lam_len), op, step_hook=step_hook)
        eps = sigma * torch.randn(len(ctx), self.space.dim, generator=gen, dtype=torch.float64) * self.interior
        _, info = method(ctx, tie_break=eps)
        return Output(info["state"], 1 + (op.steps if which == "critic" else 0), op.steps, info)

    def __call__(self, name: str, ctx, k: int, draw: int = 0, **kw) -> Output:
        gen = self.generator(name, k, draw)
        m = self.models
        with torch.no_grad():
            if name == "mse":
                return Output(m["mse"](ctx).double(), 1, 0, {})
            if name == "mdn_best":
                s, n = m["mdn"].best(ctx)
                return Output(s, n, 0, {})
            if name == "mdn_sample":
                s, n = m["mdn"].sample(ctx, gen)
                return Output(s, n, 0, {})
            if name == "ddpm":
                s, n = m["ddpm"].sample(ctx, gen)
                return Output(s, n, 0, {})
            if name == "ibc":
                c = self.s.methods.ibc
                s, n = m["ibc"].sample(ctx, gen, method=c.inference, samples=c.samples, steps=c.inference_steps,
                                       step_size=c.langevin_step_size, noise=c.langevin_noise, dfo_iters=c.dfo_iters)
                return Output(s, n, n if c.inference == "langevin" else 0, {})
        if name == "settle_mse_critic":
            return self.settle(m["mse"], "critic", ctx, gen, **kw)
        if name == "settle_mdn_critic":
            return self.settle(m["mdn"], "critic", ctx, gen, **kw)
        if name == "settle_mse_analytic":
            return self.settle(m["mse"], "analytic", ctx, gen, **kw)
        raise ConfigError(f"unknown slalom method {name!r}")


def score(out: Output, ctx, demos: dict, clearance: float, space) -> dict:
    """Per-context metrics of one method's states."""
    wp = space.decode(out.states)
    diverged = out.info.get("diverged")
    valid = is_valid(wp, ctx, clearance)
    if diverged is not None:
        valid = valid & ~diverged
    return {"valid": valid, "length_ratio": path_length(wp) / demos["shortest"].to(wp), "smoothness": smoothness(wp),
            "code": homotopy_class(wp, ctx), "waypoints": wp}


def _q(x: torch.Tensor, qs=(50, 90)) -> dict:
    x = x[torch.isfinite(x)].double().numpy()
    if x.size == 0:
        return {f"p{q}": None for q in qs}
    return {f"p{q}": float(np.percentile(x, q)) for q in qs}


def summarise(sc: dict, out: Output, seconds: float) -> dict:
    n, k = int(sc["valid"].numel()), int(sc["valid"].sum())
    lo, hi = wilson_interval(k, n)
    v = sc["valid"]
    return {"valid": k, "n": n, "validity": k / n, "wilson95": [lo, hi],
            "length_ratio_valid": _q(sc["length_ratio"][v]), "length_within_5pct": float((sc["length_ratio"][v] <= 1.05).double().mean()) if k else None,
            "smoothness_valid_mean": float(sc["smoothness"][v].mean()) if k else None,
            "net_evals_per_context": out.net_evals, "grad_evals_per_context": out.grad_evals,
            "wall_s": seconds, "wall_ms_per_context": 1e3 * seconds / n}


def coverage(methods: Methods, name: str, ctx, k: int, demos: dict, s, space, first: dict) -> dict:
    """Distinct valid homotopy classes reached per context over ``draws`` draws (draw 0 included)."""
    codes, valid = [first["code"]], [first["valid"]]
    for d in range(1, s.draws):
        sc = score(methods(name, ctx, k, d), ctx, demos, s.task.clearance, space)
        codes.append(sc["code"])
        valid.append(sc["valid"])
    codes, valid = torch.stack(codes, 1), torch.stack(valid, 1)                     # (B, draws)
    distinct = torch.tensor([len(set(c[v].tolist())) for c, v in zip(codes, valid)], dtype=torch.float64)
    return {"draws": s.draws, "classes_mean": float(distinct.mean()),
            "demo_classes_mean": float(demos["n_demos"].double().mean()),
            "validity_over_draws": float(valid.double().mean())}


def run(cfg, out_dir: Path) -> dict:
    s = cfg.slalom
    check_slalom_config(s)
    out_dir = Path(out_dir)
    timing = {}
    t0 = time.perf_counter()
    data, data_path = training_set(s)
    timing["training_set_s"] = time.perf_counter() - t0
    needed = sorted({m for name in s.run for m in METHODS[name][1]})
    models_dir = Path(s.models_dir) if s.models_dir else out_dir / "models"
    models, training = {}, {}
    if "critic" in needed and "mse" not in needed:
        needed.append("mse")                        # the critic's hard negatives come from settling the MSE proposal
    needed.sort(key=lambda m: m == "critic")        # ... so the critic trains last
    for m in needed:
        print(f"[slalom] {m}: training (or reusing) in {models_dir / m}")
        model, res = load_or_train(m, s, data, models_dir / m, proposal=models.get("mse"))
        for p in model.parameters():
            p.requires_grad_(False)
        models[m] = model
        training[m] = {k: res.get(k) for k in ("train_seconds", "steps", "heldout", "reused", "checkpoint")}
    methods = Methods(s, models)
    space = methods.space
    d = data["demos"]
    metrics = {"experiment": "slalom", "training_set": {"path": str(data_path), "contexts": int(len(d["n_demos"])),
                                                        "demos": int(len(d["states"])),
                                                        "demos_per_context": float(d["n_demos"].double().mean())},
               "training": training, "per_k": {}, "timing": timing}
    examples = {}
    for k in s.ks:
        ctx, demos = evaluation_set(s, k)
        row = {"contexts": len(ctx), "first_seed": int(ctx.seeds[0]), "demo_classes_mean": float(demos["n_demos"].double().mean()),
               "shortest_demo_length_median": float(demos["shortest"].median()), "methods": {}}
        for name in s.run:
            t1 = time.perf_counter()
            out = methods(name, ctx, k)
            seconds = time.perf_counter() - t1
            sc = score(out, ctx, demos, s.task.clearance, space)
            r = summarise(sc, out, seconds)
            if METHODS[name][2] and s.draws > 1:
                r["coverage"] = coverage(methods, name, ctx, k, demos, s, space, sc)
            row["methods"][name] = r
            if k == max(s.ks):
                examples[name] = sc["waypoints"][: s.examples]
        metrics["per_k"][str(k)] = row
        print(f"[slalom] K={k}: " + ", ".join(f"{n} {r['valid']}/{r['n']}" for n, r in row["methods"].items()))
    t1 = time.perf_counter()
    metrics["sensitivity"] = sensitivity(methods, s, space)
    metrics["compute_sweep"] = compute_sweep(methods, s, space)
    timing["sensitivity_s"] = time.perf_counter() - t1
    if "critic" in models:
        t1 = time.perf_counter()
        metrics["alignment"] = measure_alignment(methods, s)
        timing["alignment_s"] = time.perf_counter() - t1
    report(cfg, out_dir, metrics, examples)
    k6 = metrics["per_k"][str(max(s.ks))]["methods"]
    if "settle_mse_critic" in k6:
        metrics["objective"] = k6["settle_mse_critic"]["validity"]
    return metrics


def settle_states(s, space, proposal, critic, ctx, gen):
    """Learned Settling with the experiment's operator settings: (states, info). Used by the critic's
    hard-negative mining, so that it mines exactly where the evaluated operator goes."""
    m = Methods(s, {"critic": critic})
    out = m.settle(proposal, "critic", ctx, gen)
    return out.states, out.info


SETTLERS = ("settle_mse_critic", "settle_mdn_critic", "settle_mse_analytic")


def sensitivity(methods: Methods, s, space) -> dict:
    """Validity and length at K = sensitivity_k for each tie-break sigma, for every settling method."""
    ctx, demos = evaluation_set(s, s.sensitivity_k)
    out = {}
    for name in [n for n in s.run if n in SETTLERS]:
        rows = []
        for sigma in s.sigmas:
            sc = score(methods(name, ctx, s.sensitivity_k, sigma=sigma), ctx, demos, s.task.clearance, space)
            v = sc["valid"]
            rows.append({"sigma": sigma, "validity": float(v.double().mean()), **_q(sc["length_ratio"][v])})
        out[name] = rows
    return out


def compute_sweep(methods: Methods, s, space) -> dict:
    """Validity at K = sensitivity_k against the number of settling steps (the Pareto plot's curves)."""
    ctx, demos = evaluation_set(s, s.sensitivity_k)
    out = {}
    steps = sorted({max(1, int(round(s.settle.steps * f))) for f in (0.05, 0.1, 0.25, 0.5, 1.0)})
    for name in [n for n in s.run if n in SETTLERS]:
        rows = []
        for n_steps in steps:
            t0 = time.perf_counter()
            o = methods(name, ctx, s.sensitivity_k, steps=n_steps)
            sec = time.perf_counter() - t0
            sc = score(o, ctx, demos, s.task.clearance, space)
            v = sc["valid"]
            rows.append({"steps": n_steps, "net_evals_per_context": o.net_evals, "validity": float(v.double().mean()),
                         **_q(sc["length_ratio"][v]), "wall_ms_per_context": 1e3 * sec / len(ctx)})
        out[name] = rows
    return out


def measure_alignment(methods: Methods, s) -> dict:
    """delta of the learned total energy's gradient against the analytic energy's, along learned settling."""
    ctx, _ = evaluation_set(s, s.sensitivity_k)
    ctx = ctx[torch.arange(min(s.alignment_contexts, len(ctx)))]
    space = methods.space
    analytic = methods.analytic if s.settle.lam_anchor == 0 else EnergySum([methods.analytic, ProposalAnchor(s.settle.lam_anchor)])
    barrier = methods.analytic.terms[0]
    rec = AlignmentRecorder(analytic, barrier, methods.interior, s.settle.critic_lr, lipschitz_iters=10)
    out = methods("settle_mse_critic", ctx, s.sensitivity_k, step_hook=rec)
    return alignment_report(rec.finish(out.states, out.info["context"]))


# --- the report -----------------------------------------------------------------------------------
def _fmt(v, spec=".3f"):
    return "n/a" if v is None else format(v, spec)


def report(cfg, out_dir: Path, metrics: dict, examples: dict) -> None:
    from settling import plots_slalom
    s = cfg.slalom
    rep = Reporter(out_dir, cfg)
    for k, row in metrics["per_k"].items():
        lines = [f"{row['contexts']} contexts (seeds {row['first_seed']}..), {row['demo_classes_mean']:.1f} valid demonstration "
                 f"classes per context, shortest demonstration median length {row['shortest_demo_length_median']:.3f}.", "",
                 "| Method | Valid | Wilson 95% | Length / shortest (median, p90) | Within 5% | Smoothness | "
                 "Classes over draws | Net evals / ctx | Grad evals / ctx | ms / ctx |",
                 "|---|---|---|---|---|---|---|---|---|---|"]
        for name, r in row["methods"].items():
            cov = r.get("coverage")
            lr = r["length_ratio_valid"]
            lines.append(f"| {METHODS[name][0]} | {r['valid']}/{r['n']} | [{r['wilson95'][0]:.3f}, {r['wilson95'][1]:.3f}] | "
                         f"{_fmt(lr['p50'])}, {_fmt(lr['p90'])} | {_fmt(r['length_within_5pct'], '.2f')} | "
                         f"{_fmt(r['smoothness_valid_mean'], '.2e')} | "
                         f"{'' if cov is None else format(cov['classes_mean'], '.2f') + ' of ' + format(cov['demo_classes_mean'], '.1f')} | "
                         f"{r['net_evals_per_context']:.0f} | {r['grad_evals_per_context']:.0f} | {r['wall_ms_per_context']:.3f} |")
        rep.section(f"Slalom K = {k}", lines)
        rep.scalars(f"slalom_k{k}", {n: {"validity": r["validity"], "length_p50": r["length_ratio_valid"]["p50"] or float("nan")}
                                     for n, r in row["methods"].items()})
    lines = ["| Method | sigma | Valid | Length p50 | Length p90 |", "|---|---|---|---|---|"]
    for name, rows in metrics["sensitivity"].items():
        lines += [f"| {METHODS[name][0]} | {r['sigma']:.2f} | {r['validity']:.3f} | {_fmt(r['p50'])} | {_fmt(r['p90'])} |" for r in rows]
    rep.section(f"Tie-break sensitivity (K = {s.sensitivity_k})", lines)
    lines = ["| Method | Steps | Net evals / ctx | Valid | Length p50 | Length p90 | ms / ctx |", "|---|---|---|---|---|---|---|"]
    for name, rows in metrics["compute_sweep"].items():
        lines += [f"| {METHODS[name][0]} | {r['steps']} | {r['net_evals_per_context']:.0f} | {r['validity']:.3f} | "
                  f"{_fmt(r['p50'])} | {_fmt(r['p90'])} | {r['wall_ms_per_context']:.3f} |" for r in rows]
    rep.section(f"Settling steps against validity (K = {s.sensitivity_k})", lines)
    if "alignment" in metrics:
        from settling.experiments.learned import alignment_lines
        rep.section(f"Gradient alignment: learned total energy vs analytic energy (K = {s.sensitivity_k})",
                    alignment_lines(metrics["alignment"]))
    lines = ["| Model | Steps | Seconds | Held-out | Reused |", "|---|---|---|---|---|"]
    for m, t in metrics["training"].items():
        held = ", ".join(f"{k} {v:.4g}" for k, v in (t.get("heldout") or {}).items())
        lines.append(f"| {m} | {t.get('steps')} | {_fmt(t.get('train_seconds'), '.1f')} | {held} | {bool(t.get('reused'))} |")
    rep.section("Training", lines)
    if cfg.figures.enabled:
        ks = [int(k) for k in metrics["per_k"]]
        rep.figure("validity_vs_k", plots_slalom.validity_vs_k(ks, metrics["per_k"], METHODS))
        rep.figure("validity_vs_compute", plots_slalom.pareto(metrics["per_k"][str(max(ks))], metrics["compute_sweep"], METHODS, max(ks)))
        ctx, demos = evaluation_set(s, max(ks))
        rep.figure("examples", plots_slalom.examples(ctx[torch.arange(min(s.examples, len(ctx)))], examples, METHODS))
    rep.close()
