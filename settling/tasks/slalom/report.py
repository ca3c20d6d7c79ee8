"""The slalom experiment's report: per K, validity against K, the sensitivity, the compute sweep, the
gradient alignment and the training, as tables (table.md, the log), and each sweep as a TensorBoard curve."""
from __future__ import annotations

from settling.reporting.phases import alignment_lines
from settling.reporting.reporter import Reporter, fmt


def notes(cfg) -> dict:
    """What this run departs from in the paper's form, read off its config (docs/departures.md gives the
    measured effect of each switch)."""
    op, pairs = cfg.operator, cfg.task.pairs
    anchor = ("no anchor term (the paper's E_total has lam_p |s - pi(c)|^2)" if op.lam_anchor == 0 else
              f"the anchor lam_anchor = {op.lam_anchor:g} |s - {op.anchor_to}|^2")
    negatives = {
        "quality": "negatives are invalid paths and valid but longer ones, positives only short-class "
                   "demonstrations: a path-quality term the paper's margin loss does not have",
        "invalid_only": "negatives fail the validity rule and any valid demonstration may be a positive (the "
                        "paper's labelling)"}[pairs.negatives]
    multi = [n for n in cfg.run if "starts" in cfg.methods[n] and int(cfg.methods[n]["starts"]) > 1]
    return {
        "operator": f"operator.lam_anchor = {op.lam_anchor:g}: the total energy has {anchor}; operator.clip = "
                    f"{op.clip}: each context's gradient is clipped to this norm (the paper's Algorithm 1 has no clip).",
        "critic_pairs": f"task.pairs.negatives = {pairs.negatives!r}: {negatives}.",
        "multi_start": ("The paper's Settling starts from one proposal. " + (
            f"{', '.join(multi)} settle several draws of a mode-preserving model and keep the lowest final energy of "
            "the learned critic (no validity oracle)." if multi else "This run has no multi-start method.")),
    }


def counts(rows: dict) -> str:
    return ", ".join(f"{n} n/a" if "n/a" in r else f"{n} {r['valid']}/{r['n']}" for n, r in rows.items())


def report(rep: Reporter, metrics: dict, labels: dict, cfg) -> None:
    """Every table of ``experiment=slalom`` from its metrics (``labels``: {method: label})."""
    for k, row in metrics["per_k"].items():
        lines = [f"{row['contexts']} contexts (seeds {row['first_seed']}..), {row['demo_classes_mean']:.1f} valid demonstration "
                 f"classes per context, shortest demonstration median length {row['shortest_demo_length_median']:.3f}.", "",
                 "| Method | Valid | Wilson 95% | Any of N | Length / shortest (median, p90) | Within 5% | Smoothness | "
                 "Classes over draws | Net evals / ctx | Grad evals / ctx | ms / ctx | Trials |",
                 "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for name, r in row["methods"].items():
            if "n/a" in r:
                lines.append(f"| {labels[name]} | n/a: {r['n/a']} |" + " |" * 10 + f" {r.get('trials') or ''} |")
                continue
            cov = r.get("coverage")
            lr = r["length_ratio_valid"]
            anchors = (r.get("multistart") or cov or {}).get("anchors")
            any_n = "" if anchors is None else f"{anchors['any_of_n']:.3f} (N = {anchors['n']})"
            label = labels[name] + (f" ({r['diverged']} of {r['n']} diverged, counted invalid)" if r.get("diverged") else "")
            lines.append(f"| {label} | {r['valid']}/{r['n']} | [{r['wilson95'][0]:.3f}, {r['wilson95'][1]:.3f}] | {any_n} | "
                         f"{fmt(lr['p50'])}, {fmt(lr['p90'])} | {fmt(r['length_within_5pct'], '.2f')} | "
                         f"{fmt(r['smoothness_valid_mean'], '.2e')} | "
                         f"{'' if cov is None else format(cov['classes_mean'], '.2f') + ' of ' + format(cov['demo_classes_mean'], '.1f')} | "
                         f"{r['net_evals_per_context']:.0f} | {r['grad_evals_per_context']:.0f} | {r['timing']['wall_ms_per_context']:.3f} | "
                         f"{r.get('trials') or ''} |")
        multi = {n: r["multistart"] for n, r in row["methods"].items() if "multistart" in r}
        if multi:
            lines += ["", "Multi-start: the selected start against an oracle that may take any valid start.", "",
                      "| Method | Starts | Selected valid | Oracle: any start valid | Selection's loss (points) | "
                      "Valid starts | Valid classes among starts |",
                      "|---|---|---|---|---|---|---|"]
            lines += [f"| {labels[n]} | {d['starts']} | {row['methods'][n]['success']:.3f} | {d['oracle_success']:.3f} | "
                      f"{100 * (d['oracle_success'] - row['methods'][n]['success']):.1f} | "
                      f"{d['valid_starts_mean']:.3f} | {d['valid_classes_mean']:.2f} |" for n, d in multi.items()]
            split = {n: d["failures"] for n, d in multi.items() if "failures" in d}
            if split:
                lines += ["", "Where the multi-start rows fail, three disjoint parts summing to the failures: no start "
                          "valid before settling or after; some start valid before settling, none after (settling "
                          "broke it); some start valid after settling, another picked (selection). Then any start "
                          "valid, before and after settling.", "",
                          "| Method | Failed | No start valid | Settling broke it | Selection | Any start valid before | "
                          "... after |", "|---|---|---|---|---|---|---|"]
                lines += [f"| {labels[n]} | {f['failed']}/{f['n']} | {f['no_start']} | {f['settling_broke']} | "
                          f"{f['selection']} | {f['starts_any_before']:.3f} | {f['starts_any_after']:.3f} |"
                          for n, f in split.items()]
            rules = {n: d["by_select"] for n, d in multi.items() if d.get("by_select")}
            if rules:
                names = list(dict.fromkeys(k for d in rules.values() for k in d))
                lines += ["", "The same settled starts, picked by each learned rule (`select`; ties fall to the next "
                          "score, then to the draw order): validity.", "",
                          "| Method | Its rule | " + " | ".join(f"`[{k}]`" for k in names) + " |",
                          "|---" * (len(names) + 2) + "|"]
                lines += [f"| {labels[n]} | `[{','.join(multi[n].get('select', []))}]` | "
                          + " | ".join(fmt(d.get(k), ".3f") for k in names) + " |" for n, d in rules.items()]
        anchors = {n: (r.get("multistart") or r.get("coverage") or {}).get("anchors") for n, r in row["methods"].items()
                   if "n/a" not in r}
        anchors = {n: a for n, a in anchors.items() if a}
        if anchors:
            lines += ["", "The planning anchors' metrics over N samples per context (a multi-start method's starts, "
                      "before its selection; a sampler's repeated draws): solved when any sample is valid, the share "
                      "of valid samples, the share of waypoints in collision, and the waypoint variance (diversity; "
                      "over the contexts whose samples are all finite). Diverged: samples holding a NaN or inf, "
                      "counted invalid.", "",
                      "| Method | N | Any of N valid | Valid samples | Collision intensity | Waypoint variance | Diverged |",
                      "|---|---|---|---|---|---|---|"]
            lines += [f"| {labels[n]} | {a['n']} | {a['any_of_n']:.3f} | {a['free_fraction']:.3f} | "
                      f"{a['collision_intensity']:.4f} | {fmt(a['waypoint_variance'], '.4f')} | "
                      f"{a.get('diverged_samples', '')} |" for n, a in anchors.items()]
        rep.section(f"Slalom K = {k}", lines)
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
        lines += [f"| {labels[name]} | {r['sigma']:.2f} | {r['success']:.3f} | {fmt(r['p50'])} | {fmt(r['p90'])} |" for r in rows]
    rep.section(f"Tie-break sensitivity (K = {cfg.sensitivity_k})", lines)
    lines = ["| Method | Starts | Steps (settling or sampling) | Net evals / ctx | Valid | Length p50 | Length p90 | ms / ctx |",
             "|---|---|---|---|---|---|---|---|"]
    for name, rows in metrics["compute_sweep"].items():
        lines += [f"| {labels[name]} | {r.get('starts', '')} | {r.get('steps', '')} | "
                  f"{r['net_evals_per_context']:.0f} | {r['success']:.3f} | "
                  f"{fmt(r['p50'])} | {fmt(r['p90'])} | {r['timing']['wall_ms_per_context']:.3f} |" for r in rows]
    rep.section(f"Compute sweep (K = {cfg.sensitivity_k}, first {cfg.sweep_contexts} contexts)", lines)
    if metrics.get("success_vs_steps"):
        lines = ["| Method | Steps | Valid | Length p50 | Length p90 | Steps used (p50, max) |", "|---|---|---|---|---|---|"]
        for name, rows in metrics["success_vs_steps"].items():
            lines += [f"| {labels[name]} | {r['steps']} | {r['success']:.3f} | {fmt(r.get('p50'))} | {fmt(r.get('p90'))} | "
                      + (f"{r['steps_used']['p50']:.0f}, {r['steps_used']['max']}" if "steps_used" in r else "") + " |"
                      for r in rows]
        rep.section(f"Validity against settling steps (K = {cfg.sensitivity_k}, first {cfg.sweep_contexts} contexts)",
                    lines)
    for name, a in metrics.get("alignment", {}).items():
        rep.section(f"Lemma 2 and the alignment by term of {labels[name]} (K = {cfg.sensitivity_k})", alignment_lines(a))
    for name, d in (metrics.get("denoising") or {}).items():
        lines = ["Along one chain per context: the share of contexts whose predicted x0 (from z_t) is valid, "
                 "and whose z_t itself is; the last row (t = 0) is the sample.", ""]
        for n, rows in d["trace"].items():
            picks = [r for i, r in enumerate(rows) if i % max(1, len(rows) // 10) == 0 or i == len(rows) - 1]
            lines += [f"{n} denoising steps: " + ", ".join(f"t={r['t']}: {r['x0_hat_success']:.3f} "
                                                           f"({r['z_t_success']:.3f})" for r in picks), ""]
        lines.append("Held-out epsilon-MSE by t: " + ", ".join(f"{r['t_from']}-{r['t_to']}: {r['eps_mse']:.3f}"
                                                             for r in d["eps_mse_by_t"]))
        rep.section(f"Denoising diagnosis of {labels[name]} (K = {cfg.sensitivity_k})", lines)
    curves(rep, metrics, labels)
    lines = ["| Model | Steps | Seconds | Held-out | Reused |", "|---|---|---|---|---|"]
    for m, t in metrics["training"].items():
        held = ", ".join(f"{k} {v:.4g}" for k, v in (t.get("heldout") or {}).items())
        lines.append(f"| {m} | {t.get('steps')} | {fmt((t.get('timing') or {}).get('train_s'), '.1f')} | {held} | "
                     f"{bool(t.get('reused'))} |")
    rep.section("Training", lines)


def curves(rep: Reporter, metrics: dict, labels: dict) -> None:
    """Every sweep as one TensorBoard curve per method, the swept value on the step axis: validity against
    K, against the tie-break sigma (x 100), against settling steps, and against the compute sweep's
    settings (starts, or sampling steps)."""
    names = list(next(iter(metrics["per_k"].values()))["methods"])
    for name in names:
        pts = [(int(k), row["methods"][name]["success"]) for k, row in metrics["per_k"].items()
               if "n/a" not in row["methods"][name]]
        rep.curve(f"success_vs_K/{labels[name]}", pts)
    for name, rows in metrics["sensitivity"].items():
        rep.curve(f"success_vs_sigma_x100/{labels[name]}", [(r["sigma"], r["success"]) for r in rows], scale=100)
    for name, rows in (metrics.get("success_vs_steps") or {}).items():
        fixed = [r for r in rows if r["steps"] != "converged"]
        rep.curve(f"success_vs_settling_steps/{labels[name]}", [(r["steps"], r["success"]) for r in fixed])
        for r in rows:
            if r["steps"] == "converged":   # its own tag, at the median steps the stopping rule used
                rep.scalar(f"success_converged/{labels[name]}", r["success"], int((r.get("steps_used") or {}).get("p50") or 0))
    for name, rows in metrics["compute_sweep"].items():
        for axis in ("starts", "steps"):
            fixed = "steps" if axis == "starts" else "starts"
            groups = {}
            for r in rows:
                if r.get(axis) is not None:
                    groups.setdefault(r.get(fixed), []).append((r[axis], r["success"]))
            for value, pts in groups.items():
                if len(pts) > 1 and len({x for x, _ in pts}) == len(pts):
                    tail = "" if value is None else f" ({fixed} {value})"
                    rep.curve(f"compute_sweep/success_vs_{axis}/{labels[name]}{tail}", pts)
