"""Theorem 1 on the robot, the analysis behind ``eval/panda_modes.py``: where two valid demonstrator plans of one
problem have an invalid mean (the problem *splits*: its valid paths are not a convex set there), tallied per family
beside a run's verdicts, with the figures that show it."""
from __future__ import annotations

from itertools import combinations
from pathlib import Path

import numpy as np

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


def picture(task, prob, shown: dict, s: float, out: Path) -> None:
    """The arm at waypoint time ``s`` on each path of ``shown`` ({label: (W, 7)}), rendered by TinyRenderer, over
    the hand's trace along each (side view, x-z)."""
    from matplotlib.figure import Figure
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
    fig.savefig(out, dpi=110)


def report(counts: dict, rows: list, method: str, plans: int) -> None:
    """The table per family, and how near the method's paths lie to the plans' mean."""
    print(f"{plans} RRT-Connect plans per test problem; a problem splits where two valid plans' mean is invalid")
    print(f"{'family':18s} {'2+ plans':>8s} {'split':>6s} {'all-mean invalid':>16s} {method + ' valid':>16s}"
          f" {'where split':>12s} {'where agree':>12s}")
    for fam, c in counts.items():
        print(f"{fam:18s} {c['with_two_plans']:8d} {c['split']:6d} {c['mean_invalid']:16d} "
              f"{c['method_valid']:>10d}/{c['problems']:<5d} {c['method_valid_where_split']:>6d}/{c['split']:<5d}"
              f" {c['method_valid_where_agree']:>6d}/{c['agree']:<5d}")
    two = [r for r in rows if r["split"] is not None]
    if not two:
        return
    closer = sum(r["to_mean"] < r["to_nearest_plan"] for r in two)
    med = {k: np.median([r[k] for r in two]) for k in ("to_mean", "to_nearest_plan")}
    print(f"{method}'s path (RMS joint distance over the waypoints): median {med['to_mean']:.3f} rad from the "
          f"plans' mean, {med['to_nearest_plan']:.3f} from the nearest plan; "
          f"nearer the mean than every plan on {closer}/{len(two)}")


def bars(counts: dict, method: str, path: Path) -> None:
    """Per family: the share of problems that split, and the method's success overall, on those and on the rest,
    each bar labelled with its count."""
    from matplotlib.figure import Figure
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
    fig.savefig(path, dpi=110)
