"""Where the Panda's MSE proposal fails: the demonstrator's modes, and the mean of two valid paths.

    python eval/panda_modes.py <run> [--plans 4] [--method predict-mse] [--family bookshelf_tall] [KEY=VALUE ...]

Theorem 1 on the robot. The demonstrations are RRT-Connect plans, and under squared loss the best point estimate
of a path is the mean of the demonstrator's paths for that problem. This script plans each test problem of the run
``--plans`` more times with the training set's planner config (OMPL seeded apart from the training set and the
reference row; evaluation only, no model sees these plans), keeps the plans the judge passes, and judges, waypoint
by waypoint as the models see a path, the mean of every pair of them and the mean of them all. A problem *splits*
where two valid plans have an invalid mean: its valid paths are not a convex set there. Per family it prints how
often that happens beside the verdicts on ``<run>/paths/<method>.pt``, and writes ``<run>/modes/``: the numbers
(``modes.json``), a bar chart per family and the picture of one split problem (the first of ``--family`` in the
test order where the method's path fails; the pair of valid plans whose mean goes deepest into the scene), the arm
at the mean's deepest contact on each path, and the hand's trace along each path.
"""
import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from settling.cli import add_overrides, experiment_config, fail, guard
from settling.tasks.panda.modes import bars, classify, deepest, picture, report, rms, tally
from settling.tasks.panda.problems import FAMILIES


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="an experiment=panda run's folder (it holds paths/<method>.pt)")
    ap.add_argument("--plans", type=int, default=4, help="RRT-Connect plans per test problem")
    ap.add_argument("--method", default="predict-mse", help="the row whose verdicts are cross-tabulated")
    ap.add_argument("--family", default="bookshelf_tall", choices=FAMILIES, help="the picture's family")
    ap.add_argument("--per-family", type=int, default=50, help="the first N test problems of each family")
    add_overrides(ap, "panda", "task.cache_dir=DIR, operator.steps=N")
    a = ap.parse_args(argv)
    if a.per_family < 1:
        fail(f"--per-family must be >= 1, got {a.per_family}")
    if a.plans < 2:
        fail(f"--plans must be >= 2 (a pair's mean needs two plans), got {a.plans}")
    saved_path = Path(a.run) / "paths" / f"{a.method}.pt"
    from tqdm import tqdm
    from settling.tasks.panda.planner import plan_many
    from settling.tasks.panda.runs import read_paths
    from settling.tasks.panda.task import PandaTask
    cfg = experiment_config("panda", a.overrides).task
    read_paths(saved_path, cfg.waypoints)       # a file that is not a run's paths: one line, before any work
    torch.set_num_threads(2)
    task = PandaTask(cfg, progress=True)
    ctx = task.contexts("test")
    saved = task.saved_paths(saved_path, ctx)
    probs = [task.problem(ctx, i) for i in range(len(ctx))]
    seen, chosen = Counter(), []
    for i, p in enumerate(probs):                 # the first --per-family of each family, in the test order
        seen[p.family] += 1
        if seen[p.family] <= a.per_family:
            chosen.append(i)
    probs = [probs[i] for i in chosen]
    saved = {"valid": saved["valid"][chosen], "waypoints": saved["waypoints"][chosen]}
    bar = tqdm(total=len(probs), desc="panda_modes: planning", mininterval=2)
    plans = plan_many(probs, task.t.data.planner, waypoints=task.t.waypoints, seed=2_000_000, repeats=a.plans,
                      progress=lambda done, total: bar.update(done - bar.n), offsets=chosen,
                      judge=task.judge_settings())
    bar.close()
    rows, keep = [], {}
    judge = task.judge
    for i, prob in enumerate(tqdm(probs, desc="panda_modes: judging the means", mininterval=2)):
        mine = [r["path"] for r in plans[i * a.plans:(i + 1) * a.plans] if r["path"] is not None]
        judge.set_scene(prob)
        c = classify(mine, lambda w: judge.check(w).valid)
        keep[i] = mine
        m = saved["waypoints"][i].numpy()
        rows.append({"problem": prob.id, "family": prob.family, "plans": len(mine), "split": c["split"],
                     "mean_valid": c["mean_valid"], "method_valid": bool(saved["valid"][i]), "pairs": c["pairs"],
                     "to_nearest_plan": min((rms(m, q) for q in mine), default=None),
                     "to_mean": rms(m, np.mean(mine, 0)) if mine else None})
    counts = tally(rows)
    out = Path(a.run) / "modes"
    out.mkdir(exist_ok=True)
    (out / "modes.json").write_text(json.dumps({"plans": a.plans, "method": a.method, "counts": counts,
                                                "problems": rows}, indent=1))
    report(counts, rows, a.method, a.plans)
    bars(counts, a.method, out / "modes_per_family.png")
    pick = next((i for i, r in enumerate(rows) if r["family"] == a.family and r["split"] and not r["method_valid"]),
                next((i for i, r in enumerate(rows) if r["split"] and not r["method_valid"]), None))
    if pick is None:
        print("no split problem where the method fails: no picture")
        return
    judge.set_scene(probs[pick])
    depth, s, i, j = max(deepest(judge, (keep[pick][i] + keep[pick][j]) / 2) + (i, j)
                         for i, j, ok, _ in rows[pick]["pairs"] if not ok)
    A, B = keep[pick][i], keep[pick][j]
    mean = (A + B) / 2
    method = saved["waypoints"][pick].numpy()
    shown = {f"plan {i + 1} (valid)": A, f"plan {j + 1} (valid)": B,
             f"their mean ({depth * 1000:.0f} mm inside)": mean,
             f"{a.method} ({'valid' if rows[pick]['method_valid'] else 'invalid'})": method}
    picture(task, probs[pick], shown, s, out / f"modes_{probs[pick].id.replace('/', '_')}.png")
    print(f"picture: {probs[pick].id}, plans {i + 1} and {j + 1}, the mean's deepest contact {depth * 1000:.1f} mm "
          f"at waypoint time {s:.2f}; written to {out}")


if __name__ == "__main__":
    guard(main)
