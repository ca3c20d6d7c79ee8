"""The Panda experiment's report: success overall and per family, with the anchors' any-of-N, the path's quality
and its cost; the sensitivity to the tie-break and the compute sweep (table.md, the log, TensorBoard)."""
from __future__ import annotations

from settling.reporting.reporter import Reporter, fmt
from settling.reporting.slalom import alignment_lines
from settling.tasks.panda.problems import FAMILIES


def _row(label: str, r: dict) -> str:
    any_n = "" if "any_of_n" not in r else f"{r['any_of_n']:.3f} (N = {r.get('anchors', {}).get('n', '')})"
    ln = r["length_valid"]
    t = r["timing"]
    per = t.get("wall_ms_per_context")
    per = f"{per / 1e3:.3f}" if per is not None else f"{t['seconds_per_problem']['mean']:.3f}"
    return (f"| {label} | {r['valid']}/{r['n']} | {r['success']:.3f} [{r['wilson95'][0]:.3f}, {r['wilson95'][1]:.3f}] | "
            f"{any_n} | {fmt(ln['p50'], '.2f')} | {fmt(r['smoothness_valid_mean'], '.2f')} | "
            f"{r['collision_intensity']:.3f} | {fmt(r.get('net_evals_per_context'), '.0f')} | "
            f"{fmt(r.get('grad_evals_per_context'), '.0f')} | {per} | {r.get('trials', '')} |")


HEAD = ["| Method | Success | Strict success [Wilson 95%] | Any of N | Length (rad, median of valid) | Smoothness (valid) | "
        "Collision intensity | Net evals / problem | Grad evals / problem | s / problem | Trials |",
        "|---|---|---|---|---|---|---|---|---|---|---|"]


def report(rep: Reporter, metrics: dict, labels: dict) -> None:
    ts, test = metrics["training_set"], metrics["test"]
    split = metrics.get("split", "test")
    where = ("never used in training" if split == "test" else
             "validation: training problems held out of training, where configs are chosen")
    rep.section(f"Panda: the MotionBenchMaker {split} problems", [
        f"{test['problems']} {split} problems ({', '.join(f'{f} {n}' for f, n in test['per_family'].items())}), "
        f"{where}. Training: {ts['problems']} problems ({ts['originals']} originals and their perturbed "
        f"copies), {ts['demonstrations']} demonstrations from {ts['plans']} RRT-Connect plans "
        f"({ts['found']} found; {ts['heldout_problems']} problems held out for the models' held-out scores).",
        "Strict success: the one path a method returns passes the judge (PyBullet on the Panda's meshes, joint "
        "limits, 0.02 rad between checked configurations). Any of N: the anchors' metric, solved when any one of N "
        "draws (a multi-start method: its starts) passes the judge. Collision intensity: the share of waypoints in "
        "collision. Time: wall seconds per problem on this machine (the planner: per plan, in "
        "its worker).", "", *HEAD,
        *[_row(labels.get(n, n), r) for n, r in metrics["overall"].items()]])
    lines = ["| Method | " + " | ".join(FAMILIES) + " |", "|---|" + "---|" * len(FAMILIES)]
    for n in metrics["overall"]:
        cells = []
        for f in FAMILIES:
            r = metrics["per_family"][f].get(n)
            cells.append("" if r is None else f"{r['success']:.2f}" + (f" ({r['any_of_n']:.2f})" if "any_of_n" in r else ""))
        lines.append(f"| {labels.get(n, n)} | " + " | ".join(cells) + " |")
    rep.section("Strict success per family (any of N in brackets)", lines)
    picks = {n: r["selection"] for n, r in metrics["overall"].items() if "selection" in r}
    if picks:
        lines = ["Each multi-start method's settled starts, one picked per problem: the row's pick (its success), "
                 "and on the same settled paths the lowest own energy, the lowest analytic energy, the lowest own "
                 "energy among the starts the sphere model predicts free, and an oracle that takes any valid start; "
                 "then how often the sphere model predicts a start free, and how often a start it calls free, and one "
                 "it does not, passes the judge.", "",
                 "| Method | Row's pick | Lowest energy | Lowest analytic energy | Sphere model's verdict, then energy "
                 "| Oracle | Predicted free | Valid if predicted free | Valid if not |", "|---" * 9 + "|"]
        lines += [f"| {labels.get(n, n)} | {p['picked']:.3f} | {p['lowest_energy']:.3f} | {p['analytic_energy']:.3f} "
                  f"| {p['verdict_then_energy']:.3f} | {p['oracle']:.3f} | {p['predicted_free']:.3f} "
                  f"| {_share(p['valid_if_predicted_free'])} | {_share(p['valid_if_predicted_not'])} |"
                  for n, p in picks.items()]
        rep.section("Multi-start selection", lines)
    sens = metrics.get("sensitivity", {})
    if sens.get("sigma"):
        sig = [r["sigma"] for r in next(iter(sens["sigma"].values()))]
        lines = [f"On {sens['problems']} {split} problems (the first of each family's in the test order).", "",
                 "| Method | " + " | ".join(f"sigma = {s:g}" for s in sig) + " |", "|---|" + "---|" * len(sig)]
        for n, rows in sens["sigma"].items():
            lines.append(f"| {labels.get(n, n)} | " + " | ".join(f"{r['success']:.3f}" for r in rows) + " |")
        rep.section("Sensitivity to the tie-break", lines)
    sweep = metrics.get("compute_sweep", {})
    if sweep.get("curves"):
        lines = [f"On {sweep['problems']} {split} problems.", "",
                 "| Method | Point | Net evals / problem | Grad evals / problem | Success | s / problem |", "|---|---|---|---|---|---|"]
        for n, rows in sweep["curves"].items():
            for r in rows:
                point = ", ".join(f"{k} {r[k]}" for k in ("starts", "steps", "sample_steps") if k in r)
                lines.append(f"| {labels.get(n, n)} | {point} | {r['net_evals_per_context']:.0f} | "
                             f"{r['grad_evals_per_context']:.0f} | {r['success']:.3f} | "
                             f"{r['timing']['wall_ms_per_context'] / 1e3:.3f} |")
                rep.scalar(f"compute/{n}/success", r["success"], int(r["net_evals_per_context"] + r["grad_evals_per_context"]))
        rep.section("Success against compute", lines)
    al = metrics.get("alignment")
    for n, a in (al or {}).get("methods", {}).items():
        rep.section(f"Lemma 2 and the alignment by term of {labels.get(n, n)} ({al['problems']} {split} problems; "
                    "regions by the sphere model's clearance)", alignment_lines(a))
    for n, r in metrics["overall"].items():
        rep.scalar(f"success/{n}", r["success"])


def _share(v) -> str:
    return "" if v is None else f"{v:.3f}"
