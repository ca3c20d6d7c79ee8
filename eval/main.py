"""The main job: reproduce the paper, train the learned proposal and critic, evaluate the grid.

    python eval/main.py [--seeds 0 1 2] [--out runs/main/<timestamp>] [--no-figures]

Runs, in order, with the default configs: experiment=paper; for each seed, the MLP proposal, the
critic, and (unless --no-samplers) the MDN, DDPM and IBC (seed=S); experiment=learned on those
checkpoints; then one comparison table (analytic and learned rows, with delta), printed and
written to summary.md. Each phase prints one line with the time elapsed and an estimate of what
is left; the per-run tables are in each run's table.md.
"""
import argparse
import logging
import time
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from settling.aggregate import aggregate, summary_lines
from settling.cli import guard
from settling.config import CONFIG_DIR, register_configs
from settling.harness import evaluate
from settling.io import write_json
from settling.training import train, train_critic, train_proposal


def _compose(name, overrides):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name=name, overrides=overrides)
    GlobalHydra.instance().clear()
    return cfg


class Phases:
    """'[i/n] what (elapsed, ETA)' lines: the ETA assumes the phases left take the mean so far."""

    def __init__(self, n: int):
        self.n, self.i, self.t0 = n, 0, time.perf_counter()

    def start(self, what: str) -> None:
        elapsed = time.perf_counter() - self.t0
        eta = "" if self.i == 0 else f", about {elapsed / self.i * (self.n - self.i) / 60:.0f} min left"
        self.i += 1
        print(f"[{self.i}/{self.n}] {what} ({elapsed / 60:.1f} min elapsed{eta})", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description="paper reproduction + learned test, end to end")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds (default 0 1 2)")
    ap.add_argument("--out", type=Path, default=Path("runs/main") / time.strftime("%Y-%m-%d_%H-%M-%S"))
    ap.add_argument("--no-figures", action="store_true", help="skip figures (faster)")
    ap.add_argument("--no-samplers", action="store_true",
                    help="skip training and evaluating the MDN, DDPM and IBC baselines (faster)")
    args = ap.parse_args(argv)
    register_configs()
    fig = ["figures.enabled=false"] if args.no_figures else []
    samplers_on = () if args.no_samplers else ("mdn", "ddpm", "ibc")
    phases = Phases(1 + len(args.seeds) * (3 + len(samplers_on)))
    # The per-run tables go to each run's table.md and log; here only the phases and the summary.
    logging.getLogger("settling.reporting").setLevel(logging.WARNING)
    phases.start(f"paper reproduction -> {args.out / 'paper'}")
    paper = evaluate(_compose("eval", ["experiment=paper", *fig]), args.out / "paper")
    learned = []
    for i, seed in enumerate(args.seeds):
        p_dir, c_dir = args.out / f"proposal_s{seed}", args.out / f"critic_s{seed}"
        phases.start(f"seed {seed}: train the MLP proposal -> {p_dir}")
        train_proposal(_compose("train_proposal", [f"seed={seed}"]), p_dir)
        phases.start(f"seed {seed}: train the critic -> {c_dir}")
        train_critic(_compose("train_critic", [f"seed={seed}"]), c_dir)
        samplers = []
        for name in samplers_on:
            s_dir = args.out / f"{name}_s{seed}"
            phases.start(f"seed {seed}: train the {name.upper()} -> {s_dir}")
            train(_compose(f"train_{name}", [f"seed={seed}"]), s_dir)
            samplers.append(f"{name}_ckpt={s_dir}/checkpoints/last.pt")
        phases.start(f"seed {seed}: the learned grid -> {args.out / f'learned_s{seed}'}")
        learned.append(evaluate(_compose("eval", ["experiment=learned", f"proposal_ckpt={p_dir}/checkpoints/last.pt",
                                                  f"critic_ckpt={c_dir}/checkpoints/last.pt", *samplers,
                                                  *(fig if i == 0 else ["figures.enabled=false"])]),
                                args.out / f"learned_s{seed}"))
    agg = aggregate(learned, names=[str(args.out / f"learned_s{seed}") for seed in args.seeds])
    agg["wall_seconds"] = time.perf_counter() - phases.t0
    write_json(args.out / "summary.json", agg)
    text = "\n".join(["## Settling: analytic reproduction and learned test", "", *summary_lines(paper, agg)])
    (args.out / "summary.md").write_text(text + "\n")
    print("\n" + text + f"\n\nAll outputs under {args.out} ({agg['wall_seconds']:.0f} s). "
          f"TensorBoard: tensorboard --logdir {args.out}")


if __name__ == "__main__":
    guard(main)   # the project's errors, an unwritable --out and Ctrl-C: one line
