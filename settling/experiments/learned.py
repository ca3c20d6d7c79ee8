"""The learned test (paper sections 6 and 8): learned proposal and critic through the same operator.

``python eval/evaluate.py experiment=learned proposal_ckpt=PATH critic_ckpt=PATH`` evaluates the grid
proposals {mean, mlp} x energies {none, analytic, critic} on the same contexts and validity rule as
the analytic diagnostic, the paper's baselines beside them, the learned sweep, held-out contexts,
and the gradient alignment delta of Lemma 2 (``settling.alignment``).
"""
from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import torch

from settling import plots
from settling.alignment import AlignmentRecorder, alignment_report, alignment_values
from settling.checkpoints import load_model
from settling.energies.base import EnergySum, ProposalAnchor
from settling.errors import ConfigError
from settling.experiments.paper import baseline_methods, run_sweep
from settling.harness import contexts_from_cfg, method_generator, run_methods, task_from_cfg, torch_dtype
from settling.learning.models import DDPM, IBCEnergy, MDNProposal
from settling.methods.build import build_method, components_needed
from settling.methods.build import label as method_label
from settling.methods.settling import Settling, operator_config
from settling.reporting import Reporter
from settling.tasks.geometric import NOMINAL_CENTRES, PAPER_TABLE, custom_contexts, make_contexts

# The config blocks this experiment reads: metrics.json records these (and the common keys) only.
CONFIG_BLOCKS = ("contexts", "operator", "sweep", "figures", "learned", "proposal_ckpt", "critic_ckpt", "mdn_ckpt", "ddpm_ckpt",
                 "ibc_ckpt")

PROPOSALS = ("mean", "mlp")
ENERGIES = ("none", "analytic", "critic")

# Measured with the default operator, seeds 0-99 (jitter 0.08) and held-out seeds 1000-1099 (jitter 0.20).
NOTES = {
    "critic_loss": (
        "The critic's loss is the paper's margin hinge plus two terms the paper's loss does not have: "
        "critic.energy_reg * mean(E+^2 + E-^2) (0.01) and critic.grad_reg * mean |grad E(s+)|^2 (0.1). "
        "critic.grad_reg=0 critic.energy_reg=0 is the paper's loss alone. MLP proposal + critic, training seeds "
        "0, 1, 2: default loss 100/100 on every seed (held out 100/100); the paper's plain hinge 99, 89, 100/100 "
        "(held out 100, 92, 100); grad_reg=0 with energy_reg=0.01 left on (the README's earlier 'plain' run) "
        "89, 88, 90/100 (held out 83, 82, 84); energy_reg=0 with grad_reg=0.1 (seed 0) 100/100 (held out 100). "
        "Held-out ranking accuracy: 0.983 (default, seed 0), 0.982, 0.973, 0.990 (plain hinge). So the paper's "
        "plain loss succeeds on seeds 0 and 2 and fails 11/100 on seed 1; the energy penalty alone is no better "
        "than it on any seed (88-90), and the gradient penalty is what makes all three seeds reach 100/100."),
}


def load_learned(cfg):
    if not cfg.proposal_ckpt or not cfg.critic_ckpt:
        missing = [k for k in ("proposal_ckpt", "critic_ckpt") if not cfg[k]]
        raise ConfigError(f"experiment=learned needs {' and '.join(missing)}=PATH; train them with "
                          f"`python train/proposal.py` and `python train/critic.py` (each writes checkpoints/last.pt)")
    state = cfg.operator.state
    proposal, p_payload = load_model(cfg.proposal_ckpt, "proposal", state=state)
    critic, c_payload = load_model(cfg.critic_ckpt, "critic", state=state)
    for p in list(proposal.parameters()) + list(critic.parameters()):
        p.requires_grad_(False)
    return proposal, critic, {"proposal": p_payload["meta"], "critic": c_payload["meta"],
                              "proposal_config": p_payload["config"], "critic_config": c_payload["config"]}


class Grid:
    """Builds the method for (proposal, energy) with the config's operator, on one state space."""

    def __init__(self, cfg, proposal, critic):
        self.op = operator_config(cfg)
        self.task = task_from_cfg(cfg, self.op.state)
        self.space = self.task.space
        self.proposals = {"mean": self.task.mean_proposal(), "mlp": proposal}
        self.energies = {"none": None, "analytic": self.task.analytic_energy(self.op), "critic": critic}

    def method(self, proposal: str, energy: str, *, sigma=None, step_hook=None) -> Settling:
        op = self.op if sigma is None else replace(self.op, sigma=sigma)
        if energy == "none":   # the proposal alone: no tie-break, no steps
            op = replace(op, sigma=0.0, steps=0)
        return Settling(self.space, self.proposals[proposal], self.energies[energy], op, step_hook=step_hook)


SAMPLER_MODELS = {"mdn": MDNProposal, "ddpm": DDPM, "ibc": IBCEnergy}


def load_samplers(cfg) -> tuple[dict, dict]:
    """The MDN, DDPM and IBC models whose checkpoints the config names: ({name: model}, {name: meta})."""
    models, meta = {}, {}
    for name, cls in SAMPLER_MODELS.items():
        path = cfg[f"{name}_ckpt"]
        if path:
            model, payload = load_model(path, name, state=cfg.operator.state, classes={cls.__name__: cls})
            for p in model.parameters():
                p.requires_grad_(False)
            models[name], meta[name] = model, payload["meta"]
    return models, meta


def sampler_methods(cfg, grid: Grid, models: dict) -> dict:
    """The sampler methods of ``learned.samplers`` whose models are all loaded."""
    components = {"mse": grid.proposals["mlp"], "mean": grid.proposals["mean"], "critic": grid.energies["critic"],
                  "analytic": grid.energies["analytic"], **models}
    specs = cfg.learned.samplers
    return {name: build_method(name, spec, components, grid.space, grid.op) for name, spec in specs.items()
            if all(c in components for c in components_needed(spec))}


def grid_rows(grid: Grid, ctx) -> tuple[dict, dict]:
    methods = {f"{p}.{e}": grid.method(p, e) for p in PROPOSALS for e in ENERGIES}
    rows, raw = run_methods(grid.task, methods, ctx)
    nested = {p: {e: rows[f"{p}.{e}"] for e in ENERGIES} for p in PROPOSALS}
    return nested, raw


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
    space, op = grid.space, grid.op
    free = (~space.pin(ctx.start, ctx.goal).mask).to(ctx.centres.dtype)
    analytic = EnergySum([grid.energies["analytic"], ProposalAnchor(op.lam_anchor)])
    recorder = AlignmentRecorder(analytic, grid.energies["analytic"], free, op.lr,
                                 lipschitz_iters=cfg.learned.lipschitz_iters)
    method = grid.method("mlp", "critic", step_hook=recorder)
    info = method(ctx).info
    rec = recorder.finish(info["state"], info["context"], tol=cfg.learned.alignment_tol)
    return alignment_report(rec, tol=cfg.learned.alignment_tol), rec


def run(cfg, out_dir: Path) -> dict:
    timing = {}
    t0 = time.perf_counter()
    proposal, critic, meta = load_learned(cfg)
    dtype = torch_dtype(cfg.dtype)
    grid = Grid(cfg, proposal, critic)
    ctx = contexts_from_cfg(cfg)
    baselines, _ = run_methods(grid.task, baseline_methods(), ctx)
    rows, raw = grid_rows(grid, ctx)
    samplers_loaded, samplers_meta = load_samplers(cfg)
    samplers = sampler_methods(cfg, grid, samplers_loaded)
    gen = lambda name: method_generator(name)  # noqa: E731
    sampler_rows, sampler_raw = run_methods(grid.task, samplers, ctx, generator=gen)
    timing["grid_s"] = time.perf_counter() - t0
    metrics = {"experiment": "learned", "checkpoints": {"proposal": cfg.proposal_ckpt, "critic": cfg.critic_ckpt},
               "training": {**meta, **{f"{k}_meta": v for k, v in samplers_meta.items()}},
               "table": baselines, "grid": rows, "samplers": sampler_rows,
               "proposal_distance_to_conditional_mean": proposal_distance(grid, ctx), "timing": timing, "notes": NOTES}

    t0 = time.perf_counter()
    held = make_contexts(range(cfg.learned.heldout_first_seed, cfg.learned.heldout_first_seed + cfg.learned.heldout_n),
                         cfg.learned.heldout_jitter, dtype=dtype, device=cfg.device)
    metrics["heldout"] = {"jitter": cfg.learned.heldout_jitter, "first_seed": cfg.learned.heldout_first_seed,
                          **run_methods(grid.task, {"mean.analytic": grid.method("mean", "analytic"),
                                         "mlp.critic": grid.method("mlp", "critic"),
                                         "mlp.none": grid.method("mlp", "none")}, held)[0],
                          "samplers": run_methods(grid.task, samplers, held, generator=gen)[0]}
    timing["heldout_s"] = time.perf_counter() - t0
    if cfg.learned.sweep:
        t0 = time.perf_counter()
        metrics["sweep_learned"] = run_sweep(cfg, lambda sigma: grid.method("mlp", "critic", sigma=sigma))
        timing["sweep_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    metrics["alignment"], rec = measure_alignment(cfg, grid, ctx)
    timing["alignment_s"] = time.perf_counter() - t0

    reporter = Reporter(out_dir, cfg)
    table_rows = [(PAPER_TABLE[k]["label"], baselines[k], PAPER_TABLE[k]) for k in baselines]
    labels = {"none": "proposal alone", "analytic": "settle on analytic energy", "critic": "settle on critic"}
    for p in PROPOSALS:
        for e in ENERGIES:
            paper = PAPER_TABLE["settling"] if (p, e) == ("mean", "analytic") else \
                PAPER_TABLE["mean"] if (p, e) == ("mean", "none") else None
            table_rows.append((f"{p} proposal, {labels[e]}", rows[p][e], paper))
    reporter.table("Learned grid (same contexts, same validity rule)", table_rows)
    if sampler_rows:
        labels_s = {n: method_label(n, cfg.learned.samplers[n]) for n in sampler_rows}
        reporter.section("Mode-preserving samplers on the same contexts",
                         ["| Method | Success | Held-out | Smoothness | Clearance | Net evals / ctx |", "|---|---|---|---|---|---|"] +
                         [f"| {labels_s[n]} | {r['successes']}/{r['n']} | {metrics['heldout']['samplers'][n]['successes']}/{metrics['heldout']['samplers'][n]['n']} | "
                          f"{r['smoothness']:.5f} | {r['clearance']:.3f} | {r['net_evals_per_context']:.0f} |"
                          for n, r in sampler_rows.items()])
    h = metrics["heldout"]
    reporter.section(f"Held-out contexts (seeds {h['first_seed']}.., jitter {h['jitter']})",
                     ["| Method | Success |", "|---|---|"] +
                     [f"| {k} | {h[k]['successes']}/{h[k]['n']} |" for k in ("mean.analytic", "mlp.critic", "mlp.none")])
    if cfg.learned.sweep:
        reporter.sweep(metrics["sweep_learned"])
    reporter.section("Gradient alignment (mlp proposal + critic vs analytic energy)", alignment_lines(metrics["alignment"]))
    reporter.scalars("grid", {f"{p}.{e}": rows[p][e] for p in PROPOSALS for e in ENERGIES})
    reporter.scalars("heldout", {k: v for k, v in metrics["heldout"].items() if isinstance(v, dict) and "n" in v})
    if sampler_rows:
        reporter.scalars("samplers", sampler_rows)
    for r in metrics.get("sweep_learned", []):
        reporter.scalar(f"sweep_learned/{r['sweep']}_success_rate", r["successes"] / r["n"],
                        int(round(100 * (r["jitter"] if r["sweep"] == "jitter" else r["sigma"]))))
    log_alignment(reporter, rec, metrics["alignment"], cfg.learned.alignment_tol)

    if cfg.figures.enabled:
        t0 = time.perf_counter()
        show = ctx[torch.arange(min(6, len(ctx)))]
        reporter.figure("grid_trajectories", plots.context_grid(
            show, {f"{p}+{e}": raw[f"{p}.{e}"]["waypoints"][: len(show)] for p in PROPOSALS for e in ENERGIES}))
        if sampler_raw:
            reporter.figure("sampler_trajectories", plots.context_grid(
                show, {n: r["waypoints"][: len(show)] for n, r in sampler_raw.items()}))
        nominal = custom_contexts([NOMINAL_CENTRES], dtype=torch.float64)
        reporter.figure("landscapes", plots.landscape_slices(
            {"analytic barrier (lam 80)": grid.energies["analytic"], "learned critic": critic}, nominal, grid.space))
        reporter.figure("alignment_histograms", plots.alignment_histograms(rec, metrics["alignment"]))
        timing["figures_s"] = time.perf_counter() - t0
    reporter.hparams({"critic_margin": meta["critic_config"]["critic"]["margin"],
                      "critic_seed": meta["critic_config"]["seed"], "proposal_seed": meta["proposal_config"]["seed"]},
                     {"hparam/mlp_critic_success": rows["mlp"]["critic"]["success_rate"],
                      "hparam/delta_cal_median": metrics["alignment"]["all_steps"]["delta_cal"]["median"] or float("nan")})
    reporter.close()
    metrics["objective"] = rows["mlp"]["critic"]["success_rate"]
    r, h = rows["mlp"]["critic"], metrics["heldout"]["mlp.critic"]
    metrics["headline"] = (f"learned Settling (MLP proposal + critic) {r['successes']}/{r['n']}, held out "
                           f"{h['successes']}/{h['n']}; the MLP proposal alone {rows['mlp']['none']['successes']}/{r['n']}")
    return metrics


def log_alignment(reporter, rec: dict, report: dict, tol: float) -> None:
    """delta_raw, delta_cal and the cosine as TensorBoard histograms by region, and their medians and
    the lemma counts as scalars."""
    for region, values in alignment_values(rec, report["alpha"], tol=tol).items():
        for name, v in values.items():
            reporter.histogram(f"alignment/{region}/{name}", v)
        block = report[region]
        for name in ("delta_raw", "delta_cal", "cosine"):
            if block.get(name, {}).get("median") is not None:
                reporter.scalar(f"alignment/{region}/{name}_median", block[name]["median"])
        for name in ("conditions_held", "guaranteed_decrease_when_held"):
            if block["lemma"].get(name) is not None:
                reporter.scalar(f"alignment/{region}/{name}", block["lemma"][name])


def alignment_lines(a: dict) -> list[str]:
    def q(d):
        return "n/a" if d["median"] is None else f"{d['median']:.3g} [{d['p10']:.3g}, {d['p90']:.3g}]"

    lines = [f"alpha (least-squares scale) = {a['alpha']:.4g}; statistics are median [p10, p90] over states with |g| > {a['tol']}",
             "", "| Steps | States | Excluded | delta_raw | delta_cal | cosine | frac delta_cal<1 | "
             "descent when lemma holds (by the guaranteed amount) | descent otherwise |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name in ("all_steps", "constraint_active", "constraint_inactive"):
        b = a[name]
        lem = b["lemma"]
        fmt = (lambda v: "n/a" if v is None else f"{v:.3f}")
        lines.append(f"| {name} | {b['n_states']} | {fmt(b['excluded_fraction'])} | {q(b['delta_raw'])} | "
                     f"{q(b['delta_cal'])} | {q(b['cosine'])} | {fmt(b['frac_delta_cal_lt_1'])} | "
                     f"{fmt(lem['descent_when_held'])} ({fmt(lem.get('guaranteed_decrease_when_held'))}; "
                     f"n={lem['conditions_held']}) | "
                     f"{fmt(lem['descent_when_failed'])} (n={lem['conditions_failed']}) |")
    return lines

