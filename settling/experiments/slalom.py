"""The decisive learned follow-up (paper section 8) on the many-mode slalom task.

``python eval/evaluate.py experiment=slalom`` trains (or reuses, ``slalom.models_dir``) every
learned model the listed methods need, then runs all of them through the one harness on the same
evaluation contexts (``eval_n`` per K, seeds disjoint from training), scored by the task's rule,
and reports, per method and K: validity with a Wilson 95% interval, path length relative to the
context's shortest valid demonstration, smoothness, homotopy classes covered over repeated draws,
inference wall time and network / gradient evaluations per context; then the tie-break
sensitivity, a compute sweep of the settling steps, and the gradient alignment delta of the critic
against the analytic energy.

Methods are config specs (``configs/method/*.yaml``) built by ``settling.methods.build``; nothing
here knows one method from another beyond "is it a Settling method" for the sweeps.
"""
from __future__ import annotations

import time
from dataclasses import asdict, replace
from pathlib import Path

import torch
from omegaconf import OmegaConf

from settling import plots_slalom
from settling.alignment import AlignmentRecorder, alignment_report, local_lipschitz
from settling.energies.base import EnergySum, ProposalAnchor
from settling.errors import require
from settling.experiments.learned import alignment_lines
from settling.harness import cost, method_generator, run_methods
from settling.logs import get_logger
from settling.methods.build import build_method, components_needed, label
from settling.methods.samplers import DDPMSample
from settling.methods.settling import MultiStartSettling, Settling, is_learned, operator_config
from settling.reporting import Reporter
from settling.slalom.data import evaluation_set, training_set
from settling.slalom.train import CRITIC_TYPES, MODEL_CLASSES, load_or_train
from settling.tasks.slalom import SlalomTask, _quantiles, homotopy_class, is_valid

log = get_logger(__name__)

# The config blocks this experiment reads: metrics.json records these (and the common keys) only.
CONFIG_BLOCKS = ("slalom", "operator", "figures")

# Departures from the paper's form, each with its switch. The first two were measured in the previous
# revision with the flat models (now experiment=slalom_full) on a reduced run: default training (3,000
# contexts, every model at its default steps), evaluation on the first 200 contexts of each K
# (slalom.eval_n=200), methods mse, settle_mse_critic and settle_mse_analytic only, threads=1.
NOTES = {
    "multi_start": (
        "The paper's Settling starts from one proposal. MultiStartSettling settles N samples of a mode-preserving "
        "model and keeps the lowest final energy of the learned critic (no validity oracle); with N = 1 it is "
        "single-start Settling from one sample. The paper's single-start form from the MSE proposal is reported "
        "beside it (settle_mse_set_comp)."),
    "lam_anchor": (
        "The slalom operator has lam_anchor = 0 (configs/experiment/slalom.yaml), so its total energy has no "
        "anchor term at all; the paper's E_total has lam_p |s - pi(c)|^2. operator.lam_anchor=0.05 (the paper "
        "task's weight; anchor_to=proposal as configured), evaluated with the same trained models (the critic's "
        "hard negatives were mined at lam_anchor = 0): learned Settling (MSE + critic) valid 77, 75, 61, 73, "
        "58/200 for K = 2..6 against 81, 81, 70, 79, 64/200 without the anchor (K = 6: 29% vs 32%, length p50 "
        "1.013 vs 1.014); analytic Settling unchanged at every K (191, 169, 146, 89, 58/200; "
        "length quantiles equal to 3 digits)."),
    "critic_negatives": (
        "The critic's negatives include valid paths that are only longer (longer-class demonstrations, "
        "inflated demonstrations 5% longer, long noisy demonstrations, and mined settled paths more than 5% "
        "longer than the shortest demonstration), and its positives are only demonstrations of classes within "
        "1.05 x the shortest. The paper's margin loss takes s+ in V(c) and s- not in V(c): this is a path-quality "
        "term it does not have. slalom.models.critic.negatives=invalid_only is the paper's labelling (negatives, "
        "mined ones included, fail the validity rule; every demonstration may be a positive; positive_margin "
        "still applies). Retrained critic (one training seed), learned Settling (MSE + critic) valid 95, 77, 37, "
        "47, 38/200 for K = 2..6 against 81, 81, 70, 79, 64/200 with the quality negatives (K = 6: 19% [0.14, "
        "0.25] vs 32% [0.26, 0.39]); K = 6 length / shortest p50 1.021, p90 1.049 (vs 1.014, 1.038), within 5% "
        "of the shortest 0.92 (vs 0.94). Held-out ranking accuracy 0.961 (vs 0.968); at the end of training "
        "1,387 of 2,048 mined settled paths were invalid (quality: 1,261 invalid or long)."),
}


def check_slalom_config(s) -> None:
    for key in ("ks", "train_ks"):
        ks = list(s[key])
        require(len(ks) > 0 and all(1 <= k <= s.task.k_max for k in ks), f"slalom.{key}",
                f"a non-empty list of values in 1..slalom.task.k_max={s.task.k_max}", ks)
    require(s.reference_classes >= 1, "slalom.reference_classes", ">= 1", s.reference_classes)
    require(s.train_workers >= 1, "slalom.train_workers", ">= 1", s.train_workers)
    require(s.planner.max_classes >= 1, "slalom.planner.max_classes", ">= 1", s.planner.max_classes)
    require(s.eval_n >= 1, "slalom.eval_n", ">= 1", s.eval_n)
    require(s.eval_n_crowded is None or s.eval_n_crowded >= 1, "slalom.eval_n_crowded", "null or >= 1", s.eval_n_crowded)
    require(s.train_contexts >= 1, "slalom.train_contexts", ">= 1", s.train_contexts)
    require(s.heldout_contexts >= 1, "slalom.heldout_contexts", ">= 1", s.heldout_contexts)
    require(s.draws >= 1, "slalom.draws", ">= 1", s.draws)
    unknown = [m for m in s.run if m not in s.methods]
    require(not unknown, "slalom.run", f"a list of the configured methods {sorted(s.methods)}", list(s.run))
    require(s.sensitivity_k in s.ks, "slalom.sensitivity_k", f"one of slalom.ks {list(s.ks)}", s.sensitivity_k)
    require(s.models_dir is None or not Path(s.models_dir).exists() or Path(s.models_dir).is_dir(), "slalom.models_dir",
            "a directory (or a path to create)", s.models_dir)
    for name in s.models:
        m = s.models[name]
        require(m.type in MODEL_CLASSES, f"slalom.models.{name}.type", f"one of {sorted(MODEL_CLASSES)}", m.type)
        require(m.encoder in ("flat", "set"), f"slalom.models.{name}.encoder", "'flat' or 'set'", m.encoder)
        if m.type in CRITIC_TYPES and m.hard_negatives:
            require(m.mining_method in s.methods, f"slalom.models.{name}.mining_method",
                    f"one of the configured methods {sorted(s.methods)}", m.mining_method)


class SlalomMethods:
    """The methods of ``slalom.run`` built on the trained models, and their seeded generators."""

    def __init__(self, cfg, task: SlalomTask, models: dict):
        s = cfg.slalom
        self.task, self.operator = task, operator_config(cfg)
        self.components = {"analytic": task.analytic_energy(), **models}
        self.specs = s.methods
        self.methods = {name: build_method(name, s.methods[name], self.components, task.space, self.operator)
                        for name in s.run}
        self.labels = {name: label(name, s.methods[name]) for name in s.methods}

    def generator_for(self, k: int, draw: int = 0):
        return lambda name: method_generator(name, k=k, draw=draw)

    def settlers(self) -> dict:
        """The single-start Settling methods (the paper's form)."""
        return {n: m for n, m in self.methods.items() if isinstance(m, Settling)}

    def learned_settlers(self) -> dict:
        """Settling methods (single- and multi-start) that descend a learned constraint: the ones whose
        delta and step size are measured."""
        return {n: m for n, m in self.methods.items() if isinstance(m, (Settling, MultiStartSettling))
                and is_learned(m.constraint) and m.cfg.steps > 0}

    def of_type(self, cls) -> dict:
        return {n: m for n, m in self.methods.items() if isinstance(m, cls)}

    def table(self) -> dict:
        """{name: (label, components, stochastic)}, what the figures read."""
        return {n: (self.labels[n], tuple(components_needed(self.specs[n])), m.stochastic)
                for n, m in self.methods.items()}


def coverage(methods: SlalomMethods, name: str, ctx, k: int, s, first: dict, demo_classes: float) -> dict:
    """Distinct valid homotopy classes reached per context over ``draws`` draws (draw 0 included)."""
    task, method = methods.task, methods.methods[name]
    codes, valid = [first["code"]], [first["valid"]]
    for d in range(1, s.draws):
        sc = task.score(method(ctx, methods.generator_for(k, d)(name)), ctx)
        codes.append(sc["code"])
        valid.append(sc["valid"])
    codes, valid = torch.stack(codes, 1), torch.stack(valid, 1)                     # (B, draws)
    distinct = torch.tensor([len(set(c[v].tolist())) for c, v in zip(codes, valid)], dtype=torch.float64)
    return {"draws": s.draws, "classes_mean": float(distinct.mean()),
            "demo_classes_mean": demo_classes,
            "validity_over_draws": float(valid.double().mean())}


def is_critic(s, name: str) -> bool:
    return s.models[name].type in CRITIC_TYPES


def train_models(s, task: SlalomTask, data: dict, models_dir: Path, operator) -> tuple[dict, dict]:
    """Train (or reuse) every model the methods of ``slalom.run`` refer to. Critics train last: a
    critic's hard negatives come from settling with its ``mining_method`` on the current critic,
    whose other components are trained first."""
    trainable = set(s.models)
    needed = sorted({c for name in s.run for c in components_needed(s.methods[name]) if c in trainable})
    for critic in [c for c in needed if is_critic(s, c) and s.models[c].hard_negatives]:
        needed += [c for c in components_needed(s.methods[s.models[critic].mining_method])
                   if c in trainable and c not in needed and c != critic]
    needed.sort(key=lambda m: is_critic(s, m))
    models, training = {}, {}
    fresh = train_in_parallel(s, [m for m in needed if not is_critic(s, m)], models_dir)
    for m in needed:
        log.info("slalom: %s: training (or reusing) in %s", m, models_dir / m)
        settler = None
        if is_critic(s, m):
            components = {"analytic": task.analytic_energy(), **models}
            mining = s.models[m].mining_method

            def settler(critic, m=m, mining=mining, components=components):
                return build_method(mining, s.methods[mining], {**components, m: critic}, task.space, operator)
            settler.record = {"method": mining, "spec": OmegaConf.to_container(s.methods[mining], resolve=True),
                              "operator": asdict(operator)}
        model, res = load_or_train(m, s, data, models_dir / m, settler=settler)
        res = fresh.get(m, res)                 # trained by a worker just now: its metrics, not "reused"
        for p in model.parameters():
            p.requires_grad_(False)
        models[m] = model
        training[m] = {k: res.get(k) for k in ("train_seconds", "steps", "heldout", "reused", "checkpoint")}
    return models, training


def _train_worker(name: str, s_plain: dict, models_dir: str) -> dict:
    """One model, in a worker process: one torch thread, no progress bar."""
    torch.set_num_threads(1)
    s = OmegaConf.create(s_plain)
    data, _ = training_set(s, progress=False)
    _, res = load_or_train(name, s, data, Path(models_dir) / name)
    return res


def train_in_parallel(s, names: list, models_dir: Path) -> dict:
    """Train the models ``names`` that are not trained yet in ``slalom.train_workers`` processes at once
    (each at one torch thread, as the serial path is too, so the weights do not depend on the number of
    workers). Returns {name: train metrics} of those it trained; the caller then loads them."""
    todo = [m for m in names if not (models_dir / m / "checkpoints" / "last.pt").exists()]
    if s.train_workers <= 1 or len(todo) <= 1:
        return {}
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    plain = OmegaConf.to_container(s, resolve=True)
    plain["progress"] = False
    log.info("slalom: training %s in %d worker processes", ", ".join(todo), min(s.train_workers, len(todo)))
    with ProcessPoolExecutor(max_workers=min(s.train_workers, len(todo)), mp_context=mp.get_context("spawn")) as pool:
        futures = {m: pool.submit(_train_worker, m, plain, str(models_dir)) for m in todo}
        return {m: f.result() for m, f in futures.items()}


def evaluation_contexts(s, k: int):
    """The evaluation contexts of K = k, carrying their shortest reference demonstration."""
    ctx, demos = evaluation_set(s, k)
    return replace(ctx, reference_length=demos["shortest"]), demos


def run(cfg, out_dir: Path) -> dict:
    s = cfg.slalom
    task = SlalomTask(s.task, s.planner)
    check_slalom_config(s)
    out_dir = Path(out_dir)
    timing = {}
    t0 = time.perf_counter()
    data, data_path = training_set(s)
    timing["training_set_s"] = time.perf_counter() - t0
    models_dir = Path(s.models_dir) if s.models_dir else out_dir / "models"
    t0 = time.perf_counter()
    models, training = train_models(s, task, data, models_dir, operator_config(cfg))
    timing["training_s"] = time.perf_counter() - t0
    t_eval = time.perf_counter()
    methods = SlalomMethods(cfg, task, models)
    d = data["demos"]
    metrics = {"experiment": "slalom", "training_set": {"path": str(data_path), "contexts": int(len(d["n_demos"])),
                                                        "demos": int(len(d["states"])),
                                                        "demos_per_context": float(d["n_demos"].double().mean())},
               "training": training, "per_k": {}, "timing": timing, "notes": NOTES}
    examples = {}
    for k in s.ks:
        ctx, demos = evaluation_contexts(s, k)
        row = {"contexts": len(ctx), "first_seed": int(ctx.seeds[0]), "demo_classes_mean": float(demos["n_demos"].double().mean()),
               "shortest_demo_length_median": float(demos["shortest"].median()), "methods": {}}
        t1 = time.perf_counter()
        rows, raw = run_methods(task, methods.methods, ctx, generator=methods.generator_for(k))
        for name, r in rows.items():
            if "n/a" not in r:
                if isinstance(methods.methods[name], MultiStartSettling):   # its starts are its draws
                    r["multistart"] = multistart_diagnostics(task, raw[name], ctx)
                elif methods.methods[name].stochastic and s.draws > 1:
                    r["coverage"] = coverage(methods, name, ctx, k, s, raw[name], row["demo_classes_mean"])
                if k == max(s.ks):
                    examples[name] = raw[name]["waypoints"][: s.examples]
            row["methods"][name] = r
        row["seconds"] = time.perf_counter() - t1
        metrics["per_k"][str(k)] = row
        log.info("slalom: K=%d (%.0f s): %s", k, row["seconds"], _counts(row["methods"]))
    t1 = time.perf_counter()
    metrics["sensitivity"] = sensitivity(methods, s)
    timing["sensitivity_s"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    metrics["compute_sweep"] = compute_sweep(methods, s)
    timing["compute_sweep_s"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    metrics["alignment"] = {name: measure_alignment(methods, s, name) for name in methods.learned_settlers()}
    timing["alignment_s"] = time.perf_counter() - t1
    timing["evaluation_s"] = time.perf_counter() - t_eval
    report(cfg, out_dir, metrics, examples, methods)
    top = metrics["per_k"][str(max(s.ks))]["methods"]
    for name in ("settle_mdn_set_comp_x8", "settle_mse_critic"):
        if name in top and "n/a" not in top[name]:
            metrics["objective"] = top[name]["validity"]
            break
    metrics["headline"] = f"K = {max(s.ks)}: " + _counts(top)
    return metrics


def _counts(rows: dict) -> str:
    return ", ".join(f"{n} n/a" if "n/a" in r else f"{n} {r['valid']}/{r['n']}" for n, r in rows.items())


def multistart_diagnostics(task, raw: dict, ctx) -> dict:
    """What the lowest-energy selection of a multi-start method left on the table: the share of contexts
    where any start settled valid (the oracle's validity), and how many distinct valid classes the
    starts reached."""
    paths, div = raw["info"]["all_paths"], raw["info"]["all_diverged"]                # (B, N, W, 2), (B, N)
    B, N = div.shape
    rep = ctx[torch.arange(B).repeat_interleave(N)]
    flat = paths.reshape(B * N, *paths.shape[2:])
    valid = (is_valid(flat, rep, task.t.clearance).reshape(B, N) & ~div)
    codes = homotopy_class(flat, rep).reshape(B, N)
    distinct = [len(set(c[v].tolist())) for c, v in zip(codes, valid)]
    return {"starts": N, "oracle_validity": float(valid.any(1).double().mean()),
            "valid_starts_mean": float(valid.double().mean()), "valid_classes_mean": float(sum(distinct) / B)}


def sensitivity(methods: SlalomMethods, s) -> dict:
    """Validity and length at K = sensitivity_k for each tie-break sigma, for every settling method."""
    ctx, _ = evaluation_contexts(s, s.sensitivity_k)
    out = {}
    for name, method in methods.settlers().items():
        rows = []
        for sigma in s.sigmas:
            gen = methods.generator_for(s.sensitivity_k)(name)
            sc = methods.task.score(method.variant(sigma=sigma)(ctx, gen), ctx)
            v = sc["valid"]
            rows.append({"sigma": sigma, "validity": float(v.double().mean()), **_quantiles(sc["length_ratio"][v])})
        out[name] = rows
    return out


def _point(methods: SlalomMethods, method, ctx, gen, **param) -> dict:
    t0 = time.perf_counter()
    o = method(ctx, gen)
    sec = time.perf_counter() - t0
    sc = methods.task.score(o, ctx)
    v = sc["valid"]
    return {**param, "net_evals_per_context": o.net_evals, "grad_evals_per_context": o.grad_evals,
            "validity": float(v.double().mean()), **_quantiles(sc["length_ratio"][v]),
            "timing": cost(o, sec, len(ctx))["timing"]}


def compute_sweep(methods: SlalomMethods, s) -> dict:
    """Validity against compute at K = sensitivity_k, on ``slalom.sweep_contexts`` of its contexts (the
    Pareto plot's curves): each single-start Settling method over its settling steps; each multi-start
    method over its number of starts and (on a learned energy) its steps; each DDPM over its denoising
    steps, and DDPM's best-of-N over N."""
    ctx, _ = evaluation_contexts(s, s.sensitivity_k)
    ctx = ctx[torch.arange(min(s.sweep_contexts, len(ctx)))]
    p = s.pareto
    gen = methods.generator_for(s.sensitivity_k)
    out = {}
    for name, method in methods.settlers().items():
        steps = sorted({max(1, int(round(method.cfg.steps * f))) for f in p.settle_fractions})
        out[name] = [_point(methods, method.variant(steps=n), ctx, gen(name), steps=n) for n in steps]
    for name, method in methods.of_type(MultiStartSettling).items():
        if method.cfg.steps == 0:          # best-of-N selection: over N, at the sampler's steps
            out[name] = [_point(methods, method.variant(starts=n), ctx, gen(name), starts=n) for n in p.starts]
            continue
        rows = [_point(methods, method.variant(starts=n), ctx, gen(name), starts=n, steps=method.cfg.steps)
                for n in p.starts]
        for f in p.settle_fractions:
            n_steps = max(1, int(round(method.cfg.steps * f)))
            if n_steps != method.cfg.steps:
                rows.append(_point(methods, method.variant(steps=n_steps), ctx, gen(name), starts=method.starts,
                                   steps=n_steps))
        for n, n_steps in p.small:
            rows.append(_point(methods, method.variant(starts=n, steps=n_steps), ctx, gen(name), starts=n, steps=n_steps))
        out[name] = sorted(rows, key=lambda r: r["net_evals_per_context"])
    for name, method in methods.of_type(DDPMSample).items():
        T = method.model.T
        out[name] = [_point(methods, method.variant(steps=n), ctx, gen(name), denoise_steps=n)
                     for n in p.ddpm_steps if n <= T]
    return out


def measure_alignment(methods: SlalomMethods, s, name: str) -> dict:
    """delta of the learned total energy's gradient against the analytic energy's, along the run of the
    Settling method ``name`` (every start of a multi-start method), on ``alignment_contexts`` contexts
    of K = sensitivity_k; plus the step-size check: the learned energy's local Lipschitz constant L at
    the initial states, against the descent lemma's lr < 2 / L (the exact-gradient case)."""
    ctx, _ = evaluation_contexts(s, s.sensitivity_k)
    method = methods.methods[name]
    per_context = getattr(method, "starts", 1)          # a multi-start method: alignment_contexts paths in all
    ctx = ctx[torch.arange(min(max(1, -(-s.alignment_contexts // per_context)), len(ctx)))]
    analytic = methods.components["analytic"]
    lam = method.cfg.lam_anchor
    total = analytic if lam == 0 else EnergySum([analytic, ProposalAnchor(lam)])
    interior = (~methods.task.space.pin(ctx.start, ctx.goal).mask).double()
    rec = AlignmentRecorder(total, analytic.terms[0], interior, method.cfg.lr, lipschitz_iters=10)
    out = method.variant(step_hook=rec)(ctx, methods.generator_for(s.sensitivity_k)(name))
    settled = out.info.get("settled", out.info)
    report = alignment_report(rec.finish(settled["state"], settled["context"]))
    n = min(s.alignment_contexts, len(settled["init"]))
    L = local_lipschitz(method.constraint, settled["init"][:n], settled["context"][torch.arange(n)], free=interior)
    p50, p90 = float(L.median()), float(L.quantile(0.9))
    report["step_size"] = {"lr": method.cfg.lr, "L_p50": p50, "L_p90": p90, "lr_times_L_p90": method.cfg.lr * p90,
                           "stable": method.cfg.lr * p90 < 2.0}
    if method.cfg.lr * p90 >= 2.0:
        log.warning("slalom: %s: lr=%g but the learned energy's local Lipschitz constant is L=%.0f (p90) at its "
                    "starts: lr L = %.2f >= 2, so descent is not guaranteed (the lemma needs lr < 2 / L = %.2g)",
                    name, method.cfg.lr, p90, method.cfg.lr * p90, 2.0 / p90)
    return report


# --- the report -----------------------------------------------------------------------------------
def _fmt(v, spec=".3f"):
    return "n/a" if v is None else format(v, spec)


def report(cfg, out_dir: Path, metrics: dict, examples: dict, methods: SlalomMethods) -> None:
    s = cfg.slalom
    rep = Reporter(out_dir, cfg)
    for k, row in metrics["per_k"].items():
        lines = [f"{row['contexts']} contexts (seeds {row['first_seed']}..), {row['demo_classes_mean']:.1f} valid demonstration "
                 f"classes per context, shortest demonstration median length {row['shortest_demo_length_median']:.3f}.", "",
                 "| Method | Valid | Wilson 95% | Length / shortest (median, p90) | Within 5% | Smoothness | "
                 "Classes over draws | Net evals / ctx | Grad evals / ctx | ms / ctx |",
                 "|---|---|---|---|---|---|---|---|---|---|"]
        for name, r in row["methods"].items():
            if "n/a" in r:
                lines.append(f"| {methods.labels[name]} | n/a: {r['n/a']} |" + " |" * 9)
                continue
            cov = r.get("coverage")
            lr = r["length_ratio_valid"]
            lines.append(f"| {methods.labels[name]} | {r['valid']}/{r['n']} | [{r['wilson95'][0]:.3f}, {r['wilson95'][1]:.3f}] | "
                         f"{_fmt(lr['p50'])}, {_fmt(lr['p90'])} | {_fmt(r['length_within_5pct'], '.2f')} | "
                         f"{_fmt(r['smoothness_valid_mean'], '.2e')} | "
                         f"{'' if cov is None else format(cov['classes_mean'], '.2f') + ' of ' + format(cov['demo_classes_mean'], '.1f')} | "
                         f"{r['net_evals_per_context']:.0f} | {r['grad_evals_per_context']:.0f} | {r['timing']['wall_ms_per_context']:.3f} |")
        multi = {n: r["multistart"] for n, r in row["methods"].items() if "multistart" in r}
        if multi:
            lines += ["", "Multi-start: the selected start against an oracle that may take any valid start.", "",
                      "| Method | Starts | Selected valid | Oracle: any start valid | Valid starts | Valid classes among starts |",
                      "|---|---|---|---|---|---|"]
            lines += [f"| {methods.labels[n]} | {d['starts']} | {row['methods'][n]['validity']:.3f} | {d['oracle_validity']:.3f} | "
                      f"{d['valid_starts_mean']:.3f} | {d['valid_classes_mean']:.2f} |" for n, d in multi.items()]
        rep.section(f"Slalom K = {k}", lines)
        rep.scalars(f"slalom_k{k}", {n: {"validity": r["validity"], "length_p50": r["length_ratio_valid"]["p50"] or float("nan")}
                                     for n, r in row["methods"].items() if "n/a" not in r})
    ks = list(metrics["per_k"])
    names = list(metrics["per_k"][ks[0]]["methods"])
    lines = [f"Trained on K = {', '.join(map(str, s.train_ks))}. Each cell: valid / contexts, and length / shortest "
             "(median, p90) of the valid paths; n/a: the method cannot represent that K (its reason is in the K table).", "",
             "| Method | " + " | ".join(f"K = {k}" for k in ks) + " |", "|---|" + "---|" * len(ks)]
    for name in names:
        cells = []
        for k in ks:
            r = metrics["per_k"][k]["methods"][name]
            if "n/a" in r:
                cells.append("n/a")
            else:
                q = r["length_ratio_valid"]
                cells.append(f"{r['valid']}/{r['n']} ({_fmt(q['p50'], '.3f')}, {_fmt(q['p90'], '.3f')})")
        lines.append(f"| {methods.labels[name]} | " + " | ".join(cells) + " |")
    rep.section("Validity against K", lines)
    lines = ["| Method | sigma | Valid | Length p50 | Length p90 |", "|---|---|---|---|---|"]
    for name, rows in metrics["sensitivity"].items():
        lines += [f"| {methods.labels[name]} | {r['sigma']:.2f} | {r['validity']:.3f} | {_fmt(r['p50'])} | {_fmt(r['p90'])} |" for r in rows]
    rep.section(f"Tie-break sensitivity (K = {s.sensitivity_k})", lines)
    lines = ["| Method | Starts | Steps | Denoising steps | Net evals / ctx | Valid | Length p50 | Length p90 | ms / ctx |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, rows in metrics["compute_sweep"].items():
        lines += [f"| {methods.labels[name]} | {r.get('starts', '')} | {r.get('steps', '')} | {r.get('denoise_steps', '')} | "
                  f"{r['net_evals_per_context']:.0f} | {r['validity']:.3f} | "
                  f"{_fmt(r['p50'])} | {_fmt(r['p90'])} | {r['timing']['wall_ms_per_context']:.3f} |" for r in rows]
    rep.section(f"Compute sweep (K = {s.sensitivity_k}, first {s.sweep_contexts} contexts)", lines)
    for name, a in metrics.get("alignment", {}).items():
        st = a["step_size"]
        rep.section(f"Gradient alignment of {methods.labels[name]}: learned total energy vs analytic energy "
                    f"(K = {s.sensitivity_k})", alignment_lines(a) + [
                        "", f"Step size: lr = {st['lr']:g}; the learned energy's local Lipschitz constant at the initial "
                        f"states is L = {st['L_p50']:.3g} (median), {st['L_p90']:.3g} (p90): lr L = {st['lr_times_L_p90']:.2f} "
                        f"({'below' if st['stable'] else 'NOT below'} the lemma's 2)."])
    lines = ["| Model | Steps | Seconds | Held-out | Reused |", "|---|---|---|---|---|"]
    for m, t in metrics["training"].items():
        held = ", ".join(f"{k} {v:.4g}" for k, v in (t.get("heldout") or {}).items())
        lines.append(f"| {m} | {t.get('steps')} | {_fmt(t.get('train_seconds'), '.1f')} | {held} | {bool(t.get('reused'))} |")
    rep.section("Training", lines)
    if cfg.figures.enabled:
        ks = [int(k) for k in metrics["per_k"]]
        table = methods.table()
        rep.figure("validity_vs_k", plots_slalom.validity_vs_k(ks, metrics["per_k"], table, list(s.train_ks)))
        if str(s.sensitivity_k) in metrics["per_k"]:
            rep.figure("validity_vs_compute", plots_slalom.pareto(metrics["per_k"][str(s.sensitivity_k)],
                                                                  metrics["compute_sweep"], table, s.sensitivity_k))
        ctx, _ = evaluation_set(s, max(ks))
        rep.figure("examples", plots_slalom.examples(ctx[torch.arange(min(s.examples, len(ctx)))], examples, table, k=max(ks),
                                                    clearance=s.task.clearance))
    rep.close()
