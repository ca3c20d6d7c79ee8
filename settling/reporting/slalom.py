"""The slalom experiment's report: per K, validity against K, the sensitivity, the compute sweep, the
gradient alignment and the training, as tables (table.md, the log) and TensorBoard scalars."""
from __future__ import annotations

from settling.reporting.reporter import Reporter, fmt


# Departures from the paper's form, each with its switch. The first two were measured in the previous
# revision with the flat models (now experiment=slalom_full) on a reduced run: default training (3,000
# contexts, every model at its default steps), evaluation on the first 200 contexts of each K
# (eval.n=200), methods mse, settle_mse_critic and settle_mse_analytic only, threads=1.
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
        "term it does not have. task.pairs.negatives=invalid_only is the paper's labelling (negatives, "
        "mined ones included, fail the validity rule; every demonstration may be a positive; positive_margin "
        "still applies). Retrained critic (one training seed), learned Settling (MSE + critic) valid 95, 77, 37, "
        "47, 38/200 for K = 2..6 against 81, 81, 70, 79, 64/200 with the quality negatives (K = 6: 19% [0.14, "
        "0.25] vs 32% [0.26, 0.39]); K = 6 length / shortest p50 1.021, p90 1.049 (vs 1.014, 1.038), within 5% "
        "of the shortest 0.92 (vs 0.94). Held-out ranking accuracy 0.961 (vs 0.968); at the end of training "
        "1,387 of 2,048 mined settled paths were invalid (quality: 1,261 invalid or long)."),
}

def counts(rows: dict) -> str:
    return ", ".join(f"{n} n/a" if "n/a" in r else f"{n} {r['valid']}/{r['n']}" for n, r in rows.items())


def report(rep: Reporter, metrics: dict, labels: dict, cfg) -> None:
    """Every table of ``experiment=slalom`` from its metrics (``labels``: {method: label})."""
    for k, row in metrics["per_k"].items():
        lines = [f"{row['contexts']} contexts (seeds {row['first_seed']}..), {row['demo_classes_mean']:.1f} valid demonstration "
                 f"classes per context, shortest demonstration median length {row['shortest_demo_length_median']:.3f}.", "",
                 "| Method | Valid | Wilson 95% | Length / shortest (median, p90) | Within 5% | Smoothness | "
                 "Classes over draws | Net evals / ctx | Grad evals / ctx | ms / ctx |",
                 "|---|---|---|---|---|---|---|---|---|---|"]
        for name, r in row["methods"].items():
            if "n/a" in r:
                lines.append(f"| {labels[name]} | n/a: {r['n/a']} |" + " |" * 9)
                continue
            cov = r.get("coverage")
            lr = r["length_ratio_valid"]
            lines.append(f"| {labels[name]} | {r['valid']}/{r['n']} | [{r['wilson95'][0]:.3f}, {r['wilson95'][1]:.3f}] | "
                         f"{fmt(lr['p50'])}, {fmt(lr['p90'])} | {fmt(r['length_within_5pct'], '.2f')} | "
                         f"{fmt(r['smoothness_valid_mean'], '.2e')} | "
                         f"{'' if cov is None else format(cov['classes_mean'], '.2f') + ' of ' + format(cov['demo_classes_mean'], '.1f')} | "
                         f"{r['net_evals_per_context']:.0f} | {r['grad_evals_per_context']:.0f} | {r['timing']['wall_ms_per_context']:.3f} |")
        multi = {n: r["multistart"] for n, r in row["methods"].items() if "multistart" in r}
        if multi:
            lines += ["", "Multi-start: the selected start against an oracle that may take any valid start.", "",
                      "| Method | Starts | Selected valid | Oracle: any start valid | Valid starts | Valid classes among starts |",
                      "|---|---|---|---|---|---|"]
            lines += [f"| {labels[n]} | {d['starts']} | {row['methods'][n]['validity']:.3f} | {d['oracle_validity']:.3f} | "
                      f"{d['valid_starts_mean']:.3f} | {d['valid_classes_mean']:.2f} |" for n, d in multi.items()]
        rep.section(f"Slalom K = {k}", lines)
        rep.scalars(f"slalom_k{k}", {n: {"validity": r["validity"], "length_p50": r["length_ratio_valid"]["p50"] or float("nan")}
                                     for n, r in row["methods"].items() if "n/a" not in r})
    ks = list(metrics["per_k"])
    names = list(metrics["per_k"][ks[0]]["methods"])
    lines = [f"Trained on K = {', '.join(map(str, cfg.task.train_ks))}. Each cell: valid / contexts, and length / shortest "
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
                cells.append(f"{r['valid']}/{r['n']} ({fmt(q['p50'], '.3f')}, {fmt(q['p90'], '.3f')})")
        lines.append(f"| {labels[name]} | " + " | ".join(cells) + " |")
    rep.section("Validity against K", lines)
    lines = ["| Method | sigma | Valid | Length p50 | Length p90 |", "|---|---|---|---|---|"]
    for name, rows in metrics["sensitivity"].items():
        lines += [f"| {labels[name]} | {r['sigma']:.2f} | {r['validity']:.3f} | {fmt(r['p50'])} | {fmt(r['p90'])} |" for r in rows]
    rep.section(f"Tie-break sensitivity (K = {cfg.sensitivity_k})", lines)
    lines = ["| Method | Starts | Steps (settling or sampling) | Net evals / ctx | Valid | Length p50 | Length p90 | ms / ctx |",
             "|---|---|---|---|---|---|---|---|"]
    for name, rows in metrics["compute_sweep"].items():
        lines += [f"| {labels[name]} | {r.get('starts', '')} | {r.get('steps', '')} | "
                  f"{r['net_evals_per_context']:.0f} | {r['validity']:.3f} | "
                  f"{fmt(r['p50'])} | {fmt(r['p90'])} | {r['timing']['wall_ms_per_context']:.3f} |" for r in rows]
    rep.section(f"Compute sweep (K = {cfg.sensitivity_k}, first {cfg.sweep_contexts} contexts)", lines)
    if metrics.get("validity_vs_steps"):
        lines = ["| Method | Steps | Valid | Length p50 | Length p90 | Steps used (p50, max) |", "|---|---|---|---|---|---|"]
        for name, rows in metrics["validity_vs_steps"].items():
            lines += [f"| {labels[name]} | {r['steps']} | {r['validity']:.3f} | {fmt(r.get('p50'))} | {fmt(r.get('p90'))} | "
                      + (f"{r['steps_used']['p50']:.0f}, {r['steps_used']['max']}" if "steps_used" in r else "") + " |"
                      for r in rows]
        rep.section(f"Validity against settling steps (K = {cfg.sensitivity_k}, first {cfg.sweep_contexts} contexts)",
                    lines)
    for name, a in metrics.get("alignment", {}).items():
        rep.section(f"Lemma 2 and the alignment by term of {labels[name]} (K = {cfg.sensitivity_k})", alignment_lines(a))
    lines = ["| Model | Steps | Seconds | Held-out | Reused |", "|---|---|---|---|---|"]
    for m, t in metrics["training"].items():
        held = ", ".join(f"{k} {v:.4g}" for k, v in (t.get("heldout") or {}).items())
        lines.append(f"| {m} | {t.get('steps')} | {fmt((t.get('timing') or {}).get('train_s'), '.1f')} | {held} | "
                     f"{bool(t.get('reused'))} |")
    rep.section("Training", lines)


def alignment_lines(a: dict) -> list[str]:
    """The lemma on the descended energy, and the cosine of the learned terms against the analytic ones."""
    lem = a["lemma"]
    q = lambda d: "n/a" if d["median"] is None else f"{d['median']:.3g} [p90 {d['p90']:.3g}, max {d['max']:.3g}]"  # noqa: E731
    lines = [f"{a['paths']} paths x {a['steps']} steps (every {lem['every']}th step checked, {lem['steps']} steps); "
             f"eta L: {q(lem['eta_L'])}; stable (max eta L < 2): {lem['stable']}; the conditions held on "
             f"{lem['conditions_held']} steps, which decreased by the promised amount on "
             f"{lem['guaranteed_decrease_when_held']}; the energy decreased on {lem['decreased']:.3f} of all steps.", "",
             "| Gradients compared | Region | States | cosine (median [p10, p90]) |", "|---|---|---|---|"]
    for pair, regions in a["by_term"].items():
        for region, b in regions.items():
            c = b["cosine"]
            cos = "n/a" if c["median"] is None else f"{c['median']:.3f} [{c['p10']:.3f}, {c['p90']:.3f}]"
            lines.append(f"| {pair} | {region} | {b['states']} | {cos} |")
    return lines
