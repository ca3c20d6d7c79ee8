"""The learned experiment's report: the learned grid beside the paper's rows, the mode-preserving samplers,
the held-out contexts, the learned sweep and the gradient alignment of Lemma 2 (tables and TensorBoard)."""
from __future__ import annotations

from settling.alignment import alignment_values
from settling.tasks.geometric import paper_report
from settling.reporting.notes import Note
from settling.tasks.geometric.paper_report import PAPER_TABLE
from settling.reporting.reporter import Reporter
from settling.reporting.phases import alignment_lines as descended_lines

PROPOSALS = ("mean", "mlp")
ENERGIES = ("none", "analytic", "critic")
# The one name of each grid row, used by table.md, summary.md, the figures, TensorBoard and the aggregate.
# The "mlp" rows are the methods configs/method/{predict-mse-flat, settle-mse-analytic-fixed-flat,
# settle-mse-critic-fixed-flat}.yaml, and carry those files' labels (tests/test_help.py checks that they agree).
GRID_LABELS = {
    "mean.none": "mean proposal alone (the paper's mean-seeking aggregate)",
    "mean.analytic": "analytic Settling (mean + analytic energy; the paper's Settling)",
    "mean.critic": "learned critic, mean proposal",
    "mlp.none": "MSE proposal alone",
    "mlp.analytic": "analytic Settling (MSE + analytic energy)",
    "mlp.critic": "learned Settling (MSE + critic)",
}

# Measured with the default operator, seeds 0-99 (jitter 0.08) and held-out seeds 1000-1099 (jitter 0.20),
# the default critic and its training.
CRITIC_DEFAULTS = {"contexts.first_seed": 0, "contexts.n": 100, "contexts.jitter": 0.08, "heldout.first_seed": 1000,
                   "heldout.jitter": 0.2, "models.critic.model.hidden": 128, "models.critic.model.depth": 3,
                   "models.critic.model.margin": 1.0, "models.critic.model.dsm_weight": 0.0,
                   "models.critic.trainer.steps": 1500, "models.critic.trainer.batch_size": 512}
NOTES = {
    "critic_loss": Note((
        "The critic's loss is the paper's margin hinge plus two terms the paper's loss does not have: "
        "critic.energy_reg * mean(E+^2 + E-^2) (0.01) and critic.grad_reg * mean |grad E(s+)|^2 (0.1). "
        "critic.grad_reg=0 critic.energy_reg=0 is the paper's loss alone. MLP proposal + critic, training seeds "
        "0, 1, 2: default loss 100/100 on every seed (held out 100/100); the paper's plain hinge 99, 89, 100/100 "
        "(held out 100, 92, 100); grad_reg=0 with energy_reg=0.01 left on (the README's earlier 'plain' run) "
        "89, 88, 90/100 (held out 83, 82, 84); energy_reg=0 with grad_reg=0.1 (seed 0) 100/100 (held out 100). "
        "Held-out ranking accuracy: 0.983 (default, seed 0), 0.982, 0.973, 0.990 (plain hinge). So the paper's "
        "plain loss succeeds on seeds 0 and 2 and fails 11/100 on seed 1; the energy penalty alone is no better "
        "than it on any seed (88-90), and the gradient penalty is what makes all three seeds reach 100/100."), CRITIC_DEFAULTS),
}




def report(rep: Reporter, metrics: dict, labels: dict, sweep: bool) -> None:
    """Every table of ``experiment=learned`` from its metrics (``labels``: {sampler method: label})."""
    base, rows = metrics["table"], metrics["grid"]
    table_rows = [(PAPER_TABLE[k]["label"], base[k], PAPER_TABLE[k]) for k in base]
    for p in PROPOSALS:
        for e in ENERGIES:
            paper = PAPER_TABLE["settling"] if (p, e) == ("mean", "analytic") else \
                PAPER_TABLE["mean"] if (p, e) == ("mean", "none") else None
            table_rows.append((GRID_LABELS[f"{p}.{e}"], rows[p][e], paper))
    paper_report.table(rep, "Learned grid (same contexts, same validity rule)", table_rows)
    samplers, h = metrics["samplers"], metrics["heldout"]
    if samplers:
        rep.section("Mode-preserving samplers on the same contexts",
                    ["| Method | Success | Held-out | Smoothness | Clearance | Net evals / ctx |", "|---|---|---|---|---|---|"] +
                    [f"| {labels[n]} | {r['valid']}/{r['n']} | {h['samplers'][n]['valid']}/{h['samplers'][n]['n']} | "
                     f"{r['smoothness']:.5f} | {r['clearance']:.3f} | {r['net_evals_per_context']:.0f} |"
                     for n, r in samplers.items()])
    rep.section(f"Held-out contexts (seeds {h['first_seed']}.., jitter {h['jitter']})",
                ["| Method | Success |", "|---|---|"] +
                [f"| {GRID_LABELS[k]} | {h[k]['valid']}/{h[k]['n']} |" for k in ("mean.analytic", "mlp.critic", "mlp.none")])
    if sweep:
        paper_report.sweep(rep, metrics["sweep_learned"])
    rep.section("Gradient alignment (mlp proposal + critic vs analytic energy)", alignment_lines(metrics["alignment"]))
    if "descended" in metrics:
        rep.section("Lemma 2 on the energy learned Settling descends, and the critic against the barrier by region",
                    descended_lines(metrics["descended"]))
    if sweep:
        paper_report.sweep_curves(rep, metrics["sweep_learned"], f"sweep/{GRID_LABELS['mlp.critic']}")


def headline(metrics: dict) -> str:
    r, h, rows = metrics["grid"]["mlp"]["critic"], metrics["heldout"]["mlp.critic"], metrics["grid"]
    return (f"{GRID_LABELS['mlp.critic']} {r['valid']}/{r['n']}, held out "
            f"{h['valid']}/{h['n']}; {GRID_LABELS['mlp.none']} {rows['mlp']['none']['valid']}/{r['n']}")


def log_alignment(reporter, rec: dict, report: dict, tol: float) -> None:
    """delta_raw, delta_cal and the cosine as TensorBoard histograms by region (their medians are in the
    alignment table, logged as text)."""
    for region, values in alignment_values(rec, report["alpha"], tol=tol).items():
        for name, v in values.items():
            reporter.histogram(f"alignment/{region}/{name}", v)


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

