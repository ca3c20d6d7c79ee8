"""The Panda energy's validation trials: analytic Settling from the straight line on training originals (never a
test problem), under one energy and operator setting per call. This is how ``task.energy`` and the operator's
step of ``experiment=panda`` were chosen (docs/panda.md lists the trials and their scores).

    python eval/panda_energy_trials.py --per-family 10 task.energy.substeps=4 task.energy.collision=1000 \
        task.energy.margin=0.05 task.energy.limits=1000 operator.steps=50 operator.lr=0.01

The energy and the operator are ``experiment=panda``'s with the overrides given: its keys have that one source.
Prints one line: valid / problems, paths out of the joint limits, collision intensity, seconds, and success per
family.
"""
import argparse
import time

import torch

from settling.cli import add_overrides, experiment_config, fail, guard
from settling.harness import method_generator
from settling.methods.settling import Settling
from settling.tasks.panda.problems import FAMILIES
from settling.tasks.panda.task import PandaTask


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--per-family", type=int, default=10, help="training originals per family (the first n)")
    add_overrides(ap, "panda", "task.energy.substeps=N, operator.lr=X, task.cache_dir=DIR")
    a = ap.parse_args(argv)
    if a.per_family < 1:
        fail(f"--per-family must be >= 1, got {a.per_family}")
    exp = experiment_config("panda", a.overrides)
    torch.set_num_threads(2)
    task = PandaTask(exp.task, progress=True)
    probs = task.training_problems()
    idx = [i for f in FAMILIES for i in [j for j, p in enumerate(probs) if p.family == f and p.copy == 0][:a.per_family]]
    ctx = task.context_of("train", idx)
    method = Settling(task.space, task.fixed_components()["straight"], task.analytic_energy(), exp.operator)
    t0 = time.perf_counter()
    out = method(ctx, method_generator("panda_energy_trials"))
    seconds = time.perf_counter() - t0
    sc = task.score(out, ctx)
    v = sc["valid"]
    fam = " ".join(f"{f} {float(v[ctx.family == k].double().mean()):.2f}" for k, f in enumerate(FAMILIES))
    print(f"{int(v.sum())}/{len(v)} valid; out of limits {int((~sc['in_limits']).sum())}; collision intensity "
          f"{float(sc['collision_intensity'].mean()):.3f}; {seconds:.0f} s; {fam}")


if __name__ == "__main__":
    guard(main)
