"""The main job: reproduce the paper, then train and evaluate the learned test for several training seeds.

    python eval/main.py [--seeds 0 1 2] [--out runs/main/<timestamp>] [--no-figures] [--no-samplers]

Runs, in order, with the default configs: experiment=paper; for each seed, experiment=learned with
train_seed=S (which trains the MLP proposal, the critic and, unless --no-samplers, the MDN, DDPM and IBC
into its own models/ folder); then one comparison table (analytic and learned rows, mean and range over
the seeds, with delta), printed and written to summary.md. Each phase prints one line with the time
elapsed and an estimate of what is left; everything is logged to main.log; the per-run tables are in
each run's table.md.
"""
import argparse
import logging
import time
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from settling.cli import guard, register_configs
from settling.config import CONFIG_DIR
from settling.experiments.evaluator import evaluate, link_latest
from settling.io import write_json
from settling.reporting.aggregate import aggregate, summary_lines

log = logging.getLogger("settling.main")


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
        log.warning("[%d/%d] %s (%.1f min elapsed%s)", self.i, self.n, what, elapsed / 60, eta)


def main(argv=None):
    ap = argparse.ArgumentParser(description="paper reproduction + learned test, end to end")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds (default 0 1 2)")
    ap.add_argument("--out", type=Path, default=Path("runs/main") / time.strftime("%Y-%m-%d_%H-%M-%S"))
    ap.add_argument("--no-figures", action="store_true", help="skip figures (faster)")
    ap.add_argument("--no-samplers", action="store_true",
                    help="skip training and evaluating the MDN, DDPM and IBC baselines (faster)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    logging.basicConfig(level=logging.WARNING, format="%(message)s",
                        handlers=[logging.StreamHandler(), logging.FileHandler(args.out / "main.log")])
    logging.getLogger("settling").setLevel(logging.INFO)
    # The per-run tables go to each run's table.md; here only the phases, the progress and the summary.
    logging.getLogger("settling.reporting").setLevel(logging.WARNING)
    register_configs()
    fig = ["figures.enabled=false"] if args.no_figures else []
    samplers = ["samplers=[]"] if args.no_samplers else []
    phases = Phases(1 + len(args.seeds))
    phases.start(f"paper reproduction -> {args.out / 'paper'}")
    over = ["experiment=paper", *fig]
    paper = evaluate(_compose("eval", over), args.out / "paper", overrides=over, latest=False)
    learned = []
    for i, seed in enumerate(args.seeds):
        run = args.out / f"learned_s{seed}"
        phases.start(f"seed {seed}: train the models and evaluate the learned grid -> {run}")
        over = ["experiment=learned", f"train_seed={seed}", *samplers, *(fig if i == 0 else ["figures.enabled=false"])]
        learned.append(evaluate(_compose("eval", over), run, overrides=over, latest=False))
    agg = aggregate(learned, names=[str(args.out / f"learned_s{seed}") for seed in args.seeds])
    agg["timing"] = {"wall_s": time.perf_counter() - phases.t0}
    write_json(args.out / "summary.json", agg)
    text = "\n".join(["## Settling: analytic reproduction and learned test", "", *summary_lines(paper, agg)])
    (args.out / "summary.md").write_text(text + "\n")
    link_latest(args.out)   # runs/main/latest: the job, not one of its parts
    log.warning("\n%s\n\nAll outputs under %s (%.0f s). TensorBoard: tensorboard --logdir %s", text, args.out,
                agg["timing"]["wall_s"], args.out)


if __name__ == "__main__":
    guard(main)   # the project's errors, an unwritable --out and Ctrl-C: one line
