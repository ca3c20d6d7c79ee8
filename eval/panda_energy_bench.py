"""Benchmark: the Panda's analytic energy as the settling rows call it, with its gradient (each step) and alone
(each trial of the line search, and the verdict).

    python eval/panda_energy_bench.py [--problems 140] [--starts 4] [--repeats 5] [--spread 0.1] [KEY=VALUE ...]

Paths: every other test problem up to ``--problems``, each ``--starts`` times, the straight line plus smooth
random bends of ``--spread`` rad (seeded), at the task's defaults (16 waypoints; 4 configurations per segment and
16 in the end segments: 83 configurations per path). Prints the median seconds per call over ``--repeats`` calls
after one warm-up, and the configurations per second. To compare two versions of the code, run this script
against each (``PYTHONPATH=<other checkout>``) in one session and quote the ratio.
"""
import argparse
import time

import numpy as np
import torch

from settling.cli import add_overrides, experiment_config, fail, guard
from settling.tasks.panda.energy import densify
from settling.tasks.panda.pairs import bent
from settling.tasks.panda.task import PandaTask


def median_seconds(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--problems", type=int, default=140, help="test problems (every other one, up to 350)")
    ap.add_argument("--starts", type=int, default=4, help="paths per problem")
    ap.add_argument("--repeats", type=int, default=5, help="timed calls of each kind")
    ap.add_argument("--spread", type=float, default=0.1, help="the random bends' scale (rad)")
    add_overrides(ap, "panda", "task.cache_dir=DIR, operator.steps=N")
    args = ap.parse_args(argv)
    for key in ("problems", "starts", "repeats"):
        if getattr(args, key) < 1:
            fail(f"--{key} must be >= 1, got {getattr(args, key)}")
    if args.problems > 175:
        fail(f"--problems must be at most 175 (every other of the 350 test problems), got {args.problems}")
    task = PandaTask(experiment_config("panda", args.overrides).task, progress=False)
    energy = task.analytic_energy()
    rows = (torch.arange(args.problems) * 2 + 1).repeat_interleave(args.starts)
    ctx = task.contexts("test")[rows]
    straight = torch.zeros(len(rows), task.space.dim, dtype=torch.float64)
    state = bent(straight, task.t.waypoints, args.spread, np.random.default_rng(0))

    def with_grad():
        s = state.clone().requires_grad_()
        torch.autograd.grad(energy(s, ctx).sum(), s)

    def alone():
        with torch.no_grad():
            energy(state, ctx)

    dense, _ = densify(ctx[:1].path(state[:1]), energy.substeps, energy.ends)
    configs = len(rows) * (dense.shape[1] - 2)                          # the interior configurations it reads
    print(f"{len(rows)} paths ({args.problems} problems x {args.starts}), {configs} configurations per call, "
          f"{torch.get_num_threads()} threads")
    for name, fn in (("energy and gradient", with_grad), ("energy alone", alone)):
        s = median_seconds(fn, args.repeats)
        print(f"{name}: {s:.3f} s per call, {configs / s:,.0f} configurations/s")


if __name__ == "__main__":
    guard(main)
