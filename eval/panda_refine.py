"""The Panda's refinement trial: a run's returned paths, each segment cut into ``--factor`` (the new waypoints on
the straight line between the old), settled again on the analytic energy, and judged before and after. It also
says how many of the paths the sphere model's verdict calls free, and how many of those the judge passes.

    python eval/evaluate.py experiment=panda_full split=validation "run=[settle-mdn4-prim-tol-verdict4]" models_dir=DIR
    python eval/panda_refine.py runs/panda/latest/paths/settle-mdn4-prim-tol-verdict4.pt --split validation [KEY=VALUE ...]

Run it on a validation run (``split=validation``), where a trial may be chosen; on test it is a report only.
Prints the judge's count before and after, what the refinement gained and lost, and the verdict's table. The task
and the operator (step, steps, line search, stopping rule) are ``experiment=panda``'s with the overrides given
(``operator.steps=N``, ``task.cache_dir=DIR``); there is no tie-break (a refinement starts from a settled path).
"""
import argparse
import dataclasses
import time

import torch

from settling.cli import add_overrides, experiment_config, fail, guard
from settling.methods.settling import Settling
from settling.states import Euclidean
from settling.tasks.panda.runs import read_paths
from settling.tasks.panda.task import PandaTask

def finer(paths: torch.Tensor, factor: int) -> torch.Tensor:
    """(B, (W - 1) factor + 1, 7): every segment of ``paths`` (B, W, 7) cut into ``factor`` equal pieces."""
    W = paths.shape[1]
    t = torch.linspace(0, W - 1, (W - 1) * factor + 1, dtype=paths.dtype)
    i = t.floor().long().clamp(max=W - 2)
    a = (t - i)[None, :, None]
    return paths[:, i] * (1 - a) + paths[:, i + 1] * a


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", help="a run's paths/<method>.pt")
    ap.add_argument("--split", default="validation", choices=["validation", "test"], help="the run's split")
    ap.add_argument("--factor", type=int, default=2, help="pieces per segment (2: the midpoints added)")
    add_overrides(ap, "panda", "task.cache_dir=DIR, operator.steps=N")
    a = ap.parse_args(argv)
    if a.factor < 1:
        fail(f"--factor must be >= 1, got {a.factor}")
    exp = experiment_config("panda", a.overrides)
    cfg, op = exp.task, exp.operator
    read_paths(a.paths, cfg.waypoints)          # a file that is not a run's paths: one line, before any work
    torch.set_num_threads(2)
    task = PandaTask(cfg, progress=True)
    ctx = task.contexts(a.split)
    saved = task.saved_paths(a.paths, ctx)
    coarse = saved["waypoints"].to(task.dtype)
    fine = finer(coarse, a.factor)
    fine_ctx = dataclasses.replace(ctx, waypoints=fine.shape[1])
    start = fine_ctx.state_of(fine)
    settling = Settling(Euclidean(start.shape[1]), None, task.analytic_energy(), op)
    t0 = time.perf_counter()
    out = settling.relax(start, fine_ctx, tie_break=torch.zeros_like(start))
    state = out.info["state"]
    seconds = time.perf_counter() - t0
    before = task.judge_paths(coarse, ctx)["valid"]
    after = task.judge_paths(fine_ctx.path(state), fine_ctx)["valid"]
    free = task.fixed_components()["sphere_model"](ctx.state_of(coarse), ctx)
    free = free if free.dtype == torch.bool else free == 0
    n = len(before)
    print(f"before: {int(before.sum())}/{n} valid; refined ({fine.shape[1]} waypoints, {op.steps} steps, "
          f"{seconds:.0f} s): {int(after.sum())}/{n}, gained {int((after & ~before).sum())}, "
          f"lost {int((before & ~after).sum())}")
    print(f"the verdict calls {int(free.sum())} free, {int((free & before).sum())} of them valid; "
          f"of the {int((~free).sum())} it does not, {int((~free & before).sum())} valid")


if __name__ == "__main__":
    guard(main)
