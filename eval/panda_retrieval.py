"""The Panda's retrieval trial: the training demonstrations nearest to each problem as its starts, settled on the
analytic energy, one kept by the sphere model's verdict (the multi-start rows' rule), judged (the task's
``nearest`` sampler, ``settling.tasks.panda.retrieval``).

    python eval/panda_retrieval.py --split validation --starts 4 [--compare <run>/paths/<method>.pt] [KEY=VALUE ...]

A problem's neighbours are the demonstrations of the training problems trained on (never a validation or test
problem) in its family, nearest by the distance between the (start, goal) pairs. Prints the judge's count of the kept
paths, of any start and of the unsettled starts; with ``--compare`` (a run's paths on the same split), how many of
that run's failures the retrieval solves. The task and the operator are ``experiment=panda``'s, with the
overrides given (``task.cache_dir=DIR``), and no tie-break.
"""
import argparse
import time

import torch

from settling.cli import add_overrides, experiment_config, fail, guard
from settling.methods.multistart import pick_start
from settling.methods.settling import Settling
from settling.tasks.panda.runs import read_paths
from settling.tasks.panda.task import PandaTask

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--split", default="validation", choices=["validation", "test"], help="the problems")
    ap.add_argument("--starts", type=int, default=4, help="neighbours per problem")
    ap.add_argument("--compare", default=None, help="a run's paths/<method>.pt on the same split")
    add_overrides(ap, "panda", "task.cache_dir=DIR, operator.steps=N")
    a = ap.parse_args(argv)
    if a.starts < 1:
        fail(f"--starts must be >= 1, got {a.starts}")
    exp = experiment_config("panda", a.overrides)
    cfg = exp.task
    if a.compare is not None:
        read_paths(a.compare, cfg.waypoints)    # a file that is not a run's paths: one line, before any work
    torch.set_num_threads(2)
    task = PandaTask(cfg, progress=True)
    ctx = task.contexts(a.split)
    saved = task.saved_paths(a.compare, ctx) if a.compare is not None else None   # another split's: refused now
    B, k = len(ctx), a.starts
    rep = ctx[torch.arange(B).repeat_interleave(k)]
    first, _ = task.fixed_components()["nearest"].sample(rep, index=torch.arange(k).repeat(B))
    starts = rep.path(first)
    settling = Settling(task.space, None, task.analytic_energy(), exp.operator)
    t0 = time.perf_counter()
    out = settling.relax(first, rep, tie_break=torch.zeros_like(first))
    state, stats = out.info["state"], out.info["stats"]
    seconds = time.perf_counter() - t0
    energy = stats.energy[:, -1].masked_fill(stats.diverged, float("inf")).reshape(B, k)
    pick = pick_start(energy, task.fixed_components()["sphere_model"](state, rep).reshape(B, k))
    valid = task.judge_paths(rep.path(state), rep)["valid"].reshape(B, k)
    kept = valid[torch.arange(B), pick]
    raw = task.judge_paths(starts, rep)["valid"].reshape(B, k)
    print(f"{k} nearest demonstrations per problem, settled ({seconds:.0f} s): kept {int(kept.sum())}/{B}, any "
          f"{int(valid.any(1).sum())}/{B}; unsettled, any {int(raw.any(1).sum())}/{B}")
    if saved is not None:
        failed = ~saved["valid"]
        print(f"of its {int(failed.sum())} failures, the retrieval keeps a valid path on {int((kept & failed).sum())}"
              f" and has a valid start on {int((valid.any(1) & failed).sum())}")


if __name__ == "__main__":
    guard(main)
