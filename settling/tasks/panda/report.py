"""The Panda experiment's report: success overall and per family, with the anchors' any-of-N, the path's quality
and its cost; the sensitivity to the tie-break and the compute sweep (table.md, the log, TensorBoard)."""
from __future__ import annotations

from settling.reporting.reporter import Reporter, fmt
from settling.reporting.phases import alignment_lines
from settling.tasks.panda.problems import FAMILIES


def _row(label: str, r: dict) -> str:
    ln = r["length_valid"]
    single = r.get("single")
    verified = r.get("verified", {"valid": r["valid"]})["valid"]
    fine = r.get("fine_judge")
    changed = "" if not fine else f"-{fine['valid_to_invalid']} +{fine['invalid_to_valid']}"
    single = "" if single is None else f"{single['success']:.3f}"
    return (f"| {label} | {r['valid']}/{r['n']} | {r['success']:.3f} [{r['wilson95'][0]:.3f}, {r['wilson95'][1]:.3f}] | "
            f"{verified}/{r['n']} | {single} | {fmt(r.get('any_of_n'), '.3f')} (N = {r.get('candidates', 1)}) | "
            f"{fmt(ln['p50'], '.2f')} | {r['collision_intensity']:.3f} | {fmt(r.get('net_evals_per_context'), '.0f')} | "
            f"{fmt(r.get('seconds_per_problem'), '.3f')} | {changed} | {r.get('trials', '')} |")


HEAD = ["| Method | Strict | Strict success [Wilson 95%] | Verified | Single draw | Any of N | "
        "Length (rad, median of valid) | Collision intensity | Net evals / problem | s / problem | "
        "Verdicts changed at 0.005 rad | Trials |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|"]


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
        "Strict: the one path a method returns, picked among its N candidates by learned scores alone (the "
        "experiment's `select`, compared in turn; Settling: its own energy's; a sampler: the critic's, of N draws), "
        "passes the judge (PyBullet on the Panda's "
        "meshes, self-collision, joint limits, 0.02 rad between checked configurations). Verified: the same N "
        "candidates, the lowest score among those the sphere model calls free. Single draw: a sampler's first draw. "
        "Any of N: solved when any candidate passes. Every candidate is clamped to the joint limits. Verdicts "
        "changed: the strict paths judged again at 0.005 rad (valid to invalid, invalid to valid). Time: wall "
        "seconds per problem on this machine, the candidates and the pick (the reference: per plan, in its "
        "worker).", "", *HEAD,
        *[_row(labels.get(n, n), r) for n, r in metrics["overall"].items()]])
    lines = ["| Method | " + " | ".join(FAMILIES) + " |", "|---|" + "---|" * len(FAMILIES)]
    for n in metrics["overall"]:
        cells = []
        for f in FAMILIES:
            r = metrics["per_family"][f].get(n)
            cells.append("" if r is None else f"{r['success']:.2f}" +
                         (f" / {r['success_verified']:.2f}" if "success_verified" in r else ""))
        lines.append(f"| {labels.get(n, n)} | " + " | ".join(cells) + " |")
    rep.section("Success per family (strict / verified)", lines)
    picks = {n: r["by_select"] for n, r in metrics["overall"].items() if r.get("by_select")}
    if picks:
        rules = list(next(iter(picks.values())))
        lines = ["What each selection rule would pick among the same N candidates of every row that picks: the "
                 "learned scores compared in turn (energy: the scorer's energy; max_term: its largest single term), "
                 f"strict / verified, of {test['problems']}. Each row's own rule is marked *.", "",
                 "| Method | " + " | ".join(f"[{r}]" for r in rules) + " |", "|---|" + "---|" * len(rules)]
        for n, by in picks.items():
            own = ",".join(metrics["overall"][n].get("select", ["energy"]))
            lines.append(f"| {labels.get(n, n)} | " + " | ".join(
                f"{by[r]['strict']} / {by[r]['verified']}{' *' if r == own else ''}" if r in by else ""
                for r in rules) + " |")
        rep.section("Selection rules", lines)
    sens, sizes = metrics.get("sensitivity") or {}, metrics.get("phase_problems", {})
    if sens:
        sig = [r["sigma"] for r in next(iter(sens.values()))]
        lines = [f"On {sizes.get('sensitivity')} {split} problems (the first of each family's in the test order).", "",
                 "| Method | " + " | ".join(f"sigma = {s:g}" for s in sig) + " |", "|---|" + "---|" * len(sig)]
        for n, rows in sens.items():
            lines.append(f"| {labels.get(n, n)} | " + " | ".join(f"{r['success']:.3f}" for r in rows) + " |")
        rep.section("Sensitivity to the tie-break", lines)
    sweep = metrics.get("compute_sweep") or {}
    if sweep:
        lines = [f"On {sizes.get('compute_sweep')} {split} problems.", "",
                 "| Method | Point | Net evals / problem | Grad evals / problem | Success | s / problem |", "|---|---|---|---|---|---|"]
        for n, rows in sweep.items():
            for r in rows:
                point = ", ".join(f"{k} {r[k]}" for k in ("starts", "steps", "sample_steps") if k in r)
                lines.append(f"| {labels.get(n, n)} | {point} | {r['net_evals_per_context']:.0f} | "
                             f"{r['grad_evals_per_context']:.0f} | {r['success']:.3f} | "
                             f"{r['timing']['wall_ms_per_context'] / 1e3:.3f} |")
                rep.scalar(f"compute/{n}/success", r["success"], int(r["net_evals_per_context"] + r["grad_evals_per_context"]))
        rep.section("Success against compute", lines)
    for n, a in (metrics.get("alignment") or {}).items():
        rep.section(f"Lemma 2 and the alignment by term of {labels.get(n, n)} ({sizes.get('alignment')} {split} problems; "
                    "regions by the sphere model's clearance)", alignment_lines(a))
    for n, r in metrics["overall"].items():
        rep.scalar(f"success/{n}", r["success"])
