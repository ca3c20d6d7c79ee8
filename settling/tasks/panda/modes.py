"""Theorem 1 on the robot, ``python eval/evaluate.py experiment=panda_modes source=<run>``: where two valid
demonstrator plans of one problem have an invalid mean (the problem *splits*: its valid paths are not a convex set
there), tallied per family beside a run's verdicts, with the figures that show it.

The demonstrations are RRT-Connect plans, and under squared loss the best point estimate of a path is the mean of the
demonstrator's paths for that problem. ``Modes`` plans each test problem ``plans`` more times with the training set's
planner config (OMPL seeded apart from the training set and the reference row; evaluation only, no model sees these
plans), keeps the plans the judge passes, and judges, waypoint by waypoint as the models see a path, the mean of every
pair of them and the mean of them all. Per family it counts the splits beside the verdicts on the run's
``paths/<method>.pt``; its figures are a bar chart per family and the picture of one split problem (the first of
``family`` in the test order where the method's path fails; the pair of valid plans whose mean goes deepest into the
scene): the arm at the mean's deepest contact on each path, and the hand's trace along each path.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from itertools import combinations

import numpy as np
from matplotlib.figure import Figure

from settling.errors import require
from settling.reporting.reporter import Reporter
from settling.tasks.panda.analyses import PandaAnalysis, RunPathsConfig
from settling.tasks.panda.planner import plan_many
from settling.tasks.panda.problems import FAMILIES


def classify(plans: list, valid) -> dict:
    """The modes' verdict on one problem from its valid ``plans`` ((W, 7) arrays) and ``valid`` (path -> bool):
    'pairs' [(i, j, the mean's verdict, the largest joint-space distance between the two at a waypoint)], 'split'
    (a pair's mean is invalid; None with fewer than 2 plans) and 'mean_valid' (the mean of all the plans)."""
    pairs = [(i, j, bool(valid((plans[i] + plans[j]) / 2)), float(np.linalg.norm(plans[i] - plans[j], axis=1).max()))
             for i, j in combinations(range(len(plans)), 2)]
    if len(plans) < 2:
        return {"pairs": pairs, "split": None, "mean_valid": None}
    return {"pairs": pairs, "split": not all(p[2] for p in pairs),
            "mean_valid": bool(valid(np.mean(np.stack(plans), axis=0)))}


def tally(rows: list) -> dict:
    """Counts over problems: rows of {'family', 'plans', 'split', 'mean_valid', 'method_valid'}."""
    out = {}
    for fam in [*FAMILIES, "overall"]:
        r = [x for x in rows if fam == "overall" or x["family"] == fam]
        two = [x for x in r if x["split"] is not None]
        split = [x for x in two if x["split"]]
        agree = [x for x in two if not x["split"]]
        out[fam] = {"problems": len(r), "with_two_plans": len(two), "split": len(split),
                    "mean_invalid": sum(not x["mean_valid"] for x in two),
                    "method_valid": sum(x["method_valid"] for x in r),
                    "method_valid_where_split": sum(x["method_valid"] for x in split),
                    "method_valid_where_agree": sum(x["method_valid"] for x in agree),
                    "agree": len(agree)}
    return out


def rms(a: np.ndarray, b: np.ndarray) -> float:
    """The RMS over the waypoints of the joint-space distance between two paths (W, 7)."""
    return float(np.sqrt(((a - b) ** 2).sum(1).mean()))


def at(path: np.ndarray, s: float) -> np.ndarray:
    """The configuration at waypoint time ``s`` in [0, W - 1], linear between waypoints."""
    i = min(int(np.floor(s)), len(path) - 2)
    return path[i] + (s - i) * (path[i + 1] - path[i])


def deepest(judge, path: np.ndarray, steps: int = 20) -> tuple:
    """(depth, waypoint time): the deepest excess penetration along ``path`` (``steps`` configurations a segment)
    and where it is."""
    times = np.linspace(0, len(path) - 1, (len(path) - 1) * steps + 1)
    depths = [judge.excess(at(path, s)) for s in times]
    k = int(np.argmax(depths))
    return float(depths[k]), float(times[k])


def crop(frames: dict, margin: int = 6) -> dict:
    """The frames cut to the box around everything that is not the background (the corner pixel's colour)."""
    ink = np.any([np.any(f != f[0, 0], axis=-1) for f in frames.values()], axis=0)
    rows, cols = np.nonzero(ink.any(1))[0], np.nonzero(ink.any(0))[0]
    if not len(rows):
        return frames
    r0, r1 = max(0, rows[0] - margin), rows[-1] + margin + 1
    c0, c1 = max(0, cols[0] - margin), cols[-1] + margin + 1
    return {k: f[r0:r1, c0:c1] for k, f in frames.items()}


def picture(task, prob, shown: dict, s: float) -> Figure:
    """The arm at waypoint time ``s`` on each path of ``shown`` ({label: (W, 7)}), rendered by TinyRenderer, over
    the hand's trace along each (side view, x-z)."""
    from settling.tasks.panda.plots import Renderer
    r = Renderer(640, 480)
    try:
        r.set_scene(prob)
        frames = crop({k: r.frame(at(p, s)) for k, p in shown.items()})
        W = len(next(iter(shown.values())))
        hand = {k: np.array([r.hand(at(p, t)) for t in np.linspace(0, W - 1, 121)]) for k, p in shown.items()}
    finally:
        r.close()
    fig = Figure(figsize=(3.2 * len(shown), 7.5))
    for n, (k, img) in enumerate(frames.items()):
        ax = fig.add_subplot(2, len(shown), n + 1)
        ax.imshow(img)
        ax.set_title(k, fontsize=9)
        ax.axis("off")
    ax = fig.add_subplot(2, 1, 2)
    for k, h in hand.items():
        ax.plot(h[:, 0], h[:, 2], label=k)
        ax.plot(*at(h[:, [0, 2]], s * 120 / (W - 1)), "o", color=ax.lines[-1].get_color())
    ax.set_xlabel("hand x (m)")
    ax.set_ylabel("hand z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    ax.set_title(f"{prob.id}: the hand's trace (side view); dots: the arm shown above", fontsize=9)
    fig.tight_layout()
    return fig


def report_lines(counts: dict, rows: list, method: str, plans: int) -> list[str]:
    """The table per family, and how near the method's paths lie to the plans' mean."""
    lines = [f"{plans} RRT-Connect plans per test problem; a problem splits where two valid plans' mean is invalid",
             "", f"| family | 2+ plans | split | all-mean invalid | {method} valid | where split | where agree |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {fam} | {c['with_two_plans']} | {c['split']} | {c['mean_invalid']} | {c['method_valid']}/"
              f"{c['problems']} | {c['method_valid_where_split']}/{c['split']} | {c['method_valid_where_agree']}/"
              f"{c['agree']} |" for fam, c in counts.items()]
    two = [r for r in rows if r["split"] is not None]
    if two:
        closer = sum(r["to_mean"] < r["to_nearest_plan"] for r in two)
        med = {k: np.median([r[k] for r in two]) for k in ("to_mean", "to_nearest_plan")}
        lines += ["", f"{method}'s path (RMS joint distance over the waypoints): median {med['to_mean']:.3f} rad from "
                  f"the plans' mean, {med['to_nearest_plan']:.3f} from the nearest plan; nearer the mean than every "
                  f"plan on {closer}/{len(two)}"]
    return lines


def bars(counts: dict, method: str) -> Figure:
    """Per family: the share of problems that split, and the method's success overall, on those and on the rest,
    each bar labelled with its count."""
    groups = [*FAMILIES, "overall"]
    fig = Figure(figsize=(12, 4.4))
    ax = fig.add_subplot(111)
    x = np.arange(len(groups))
    shown = [("split", "with_two_plans", "two valid plans with an invalid mean (split), of those with two"),
             ("method_valid", "problems", f"{method} valid"),
             ("method_valid_where_split", "split", f"{method} valid, on the split problems"),
             ("method_valid_where_agree", "agree", f"{method} valid, on the others with two plans")]
    for k, (num, den, label) in enumerate(shown):
        n = np.array([counts[g][num] for g in groups])
        d = np.array([counts[g][den] for g in groups])
        at_x = x + (k - 1.5) * 0.2
        ax.bar(at_x, n / np.maximum(d, 1), 0.2, label=label)
        for xi, ni, di in zip(at_x, n, d):
            ax.text(xi, ni / max(di, 1) + 0.01, f"{ni}/{di}", ha="center", va="bottom", fontsize=6, rotation=90)
    ax.set_xticks(x, groups, rotation=20)
    ax.set_ylim(0, 1.15)
    ax.set_ylabel("share of the test problems")
    ax.legend(fontsize=8, ncol=2, loc="lower center", bbox_to_anchor=(0.5, 1.0))
    fig.tight_layout()
    return fig


@dataclass
class ModesConfig(RunPathsConfig):
    plans: int = 4                   # RRT-Connect plans per test problem (a pair's mean needs two)
    family: str = "bookshelf_tall"   # the family of the pictured split problem
    per_family: int = 50             # the first N test problems of each family

    def __post_init__(self):
        require(self.plans >= 2, "plans", ">= 2 (a pair's mean needs two plans)", self.plans)
        require(self.per_family >= 1, "per_family", ">= 1", self.per_family)
        require(self.family in FAMILIES, "family", f"one of {list(FAMILIES)}", self.family)
        super().__post_init__()                     # the paths file last: the values first, then the disk


class Modes(PandaAnalysis):
    """Where the Panda's MSE proposal fails: the demonstrator's modes, and the mean of two valid paths."""

    name = "panda_modes"
    Config = ModesConfig

    def own(self) -> dict:
        from tqdm import tqdm
        cfg = self.cfg
        task = self.make_task()
        ctx = task.contexts("test")
        saved = task.saved_paths(cfg.paths_file, ctx)
        probs = [task.problem(ctx, i) for i in range(len(ctx))]
        seen, chosen = Counter(), []
        for i, p in enumerate(probs):                 # the first per_family of each family, in the test order
            seen[p.family] += 1
            if seen[p.family] <= cfg.per_family:
                chosen.append(i)
        self.probs = probs = [probs[i] for i in chosen]
        self.method_paths = saved["waypoints"][chosen].numpy()
        verdicts = saved["valid"][chosen]
        bar = tqdm(total=len(probs), desc="panda_modes: planning", mininterval=2)
        plans = plan_many(probs, task.t.data.planner, waypoints=task.t.waypoints, seed=2_000_000, repeats=cfg.plans,
                          progress=lambda done, total: bar.update(done - bar.n), offsets=chosen,
                          judge=task.judge_settings())
        bar.close()
        rows, self.plans = [], {}
        judge = task.judge
        for i, prob in enumerate(tqdm(probs, desc="panda_modes: judging the means", mininterval=2)):
            mine = [r["path"] for r in plans[i * cfg.plans:(i + 1) * cfg.plans] if r["path"] is not None]
            judge.set_scene(prob)
            c = classify(mine, lambda w: judge.check(w).valid)
            self.plans[i] = mine
            m = self.method_paths[i]
            rows.append({"problem": prob.id, "family": prob.family, "plans": len(mine), "split": c["split"],
                         "mean_valid": c["mean_valid"], "method_valid": bool(verdicts[i]), "pairs": c["pairs"],
                         "to_nearest_plan": min((rms(m, q) for q in mine), default=None),
                         "to_mean": rms(m, np.mean(mine, 0)) if mine else None})
        return {"modes": {"source": str(cfg.paths_file), "plans": cfg.plans, "method": cfg.row,
                          "counts": tally(rows), "problems": rows}}

    def report(self, rep: Reporter) -> None:
        m = self.metrics["modes"]
        rep.section("Theorem 1 on the robot: the demonstrator's modes",
                    report_lines(m["counts"], m["problems"], m["method"], m["plans"]))

    def figures(self, rep: Reporter) -> None:
        cfg, m = self.cfg, self.metrics["modes"]
        rows = m["problems"]
        rep.figure("modes_per_family", bars(m["counts"], cfg.row))
        pick = next((i for i, r in enumerate(rows) if r["family"] == cfg.family and r["split"]
                     and not r["method_valid"]),
                    next((i for i, r in enumerate(rows) if r["split"] and not r["method_valid"]), None))
        if pick is None:
            rep.section("The pictured problem", ["no split problem where the method fails: no picture"])
            return
        judge, prob, keep = self.task.judge, self.probs[pick], self.plans[pick]
        judge.set_scene(prob)
        depth, s, i, j = max(deepest(judge, (keep[i] + keep[j]) / 2) + (i, j)
                             for i, j, ok, _ in rows[pick]["pairs"] if not ok)
        shown = {f"plan {i + 1} (valid)": keep[i], f"plan {j + 1} (valid)": keep[j],
                 f"their mean ({depth * 1000:.0f} mm inside)": (keep[i] + keep[j]) / 2,
                 f"{cfg.row} ({'valid' if rows[pick]['method_valid'] else 'invalid'})": self.method_paths[pick]}
        name = f"modes_{prob.id.replace('/', '_')}"
        rep.figure(name, picture(self.task, prob, shown, s))
        rep.section("The pictured problem", [f"{prob.id}, plans {i + 1} and {j + 1}, the mean's deepest contact "
                                             f"{depth * 1000:.1f} mm at waypoint time {s:.2f}: figures/{name}.png"])
