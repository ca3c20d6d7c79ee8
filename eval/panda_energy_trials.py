"""The Panda energy's validation trials: analytic Settling from the straight line on training originals (never a
test problem), under one energy and operator setting per call. This is how ``task.energy`` and the operator's
step in ``configs/task/panda.yaml`` and ``configs/operator/panda.yaml`` were chosen (docs/panda.md lists the
trials and their scores).

    python eval/panda_energy_trials.py --per-family 10 --steps 50 --lr 0.01 --substeps 4 --collision 1000 \\
        --margin 0.05 --limits 1000

Prints one line: valid / problems, paths out of the joint limits, collision intensity, seconds, and success
per family. The operator's other settings are those of ``configs/operator/panda.yaml``.
"""
import argparse
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from settling.cli import fail, guard
from settling.harness import method_generator
from settling.methods.settling import Settling
from settling.operator import OperatorConfig
from settling.tasks.panda.problems import FAMILIES
from settling.tasks.panda.config import EnergyConfig, PandaConfig
from settling.tasks.panda.task import PandaTask

OPERATOR = Path(__file__).resolve().parents[1] / "configs" / "operator" / "panda.yaml"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--per-family", type=int, default=10, help="training originals per family (the first n)")
    ap.add_argument("--steps", type=int, default=50, help="settling steps")
    ap.add_argument("--lr", type=float, default=0.01, help="the operator's step")
    ap.add_argument("--substeps", type=int, default=4, help="configurations per segment the collision term reads")
    ap.add_argument("--ends", type=int, default=16, help="configurations in the first and last segment (0: substeps)")
    ap.add_argument("--collision", type=float, default=1000.0, help="collision hinge weight")
    ap.add_argument("--margin", type=float, default=0.05, help="collision margin (m)")
    ap.add_argument("--limits", type=float, default=1000.0, help="joint-limit weight")
    ap.add_argument("--cache-dir", default="data/cache", help="the task's cache (problems, training set)")
    a = ap.parse_args(argv)
    if a.per_family < 1 or a.steps < 0:
        fail(f"--per-family must be >= 1 and --steps >= 0, got {a.per_family} and {a.steps}")
    torch.set_num_threads(2)
    energy = EnergyConfig(substeps=a.substeps, ends=a.ends, collision=a.collision, margin=a.margin, limits=a.limits)
    task = PandaTask(PandaConfig(cache_dir=a.cache_dir, energy=energy), progress=True)
    probs = task.training_problems()
    idx = [i for f in FAMILIES for i in [j for j, p in enumerate(probs) if p.family == f and p.copy == 0][:a.per_family]]
    ctx = task.context_of("train", idx)
    op = OmegaConf.to_container(OmegaConf.load(OPERATOR))
    op.update(steps=a.steps, lr=a.lr)
    method = Settling(task.space, task.fixed_components()["straight"], task.analytic_energy(), OperatorConfig(**op))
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
