"""The main job: reproduce the paper, train the learned proposal and critic, evaluate the grid.

    python eval/main.py [--seeds 0 1 2] [--out runs/main/<timestamp>] [--no-figures]

Runs, in order, with the default configs: experiment=paper; for each seed, train/proposal.py
and train/critic.py (seed=S); experiment=learned on those checkpoints; then one comparison
table (analytic and learned rows, with delta) printed and written to summary.md.
"""
import argparse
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
    t0 = time.perf_counter()
    print(f"[1/3] paper reproduction -> {args.out / 'paper'}")
    paper = evaluate(_compose("eval", ["experiment=paper", *fig]), args.out / "paper")
    learned = []
    for i, seed in enumerate(args.seeds):
        print(f"[2/3] training seed {seed} ({i + 1}/{len(args.seeds)})")
        p_dir, c_dir = args.out / f"proposal_s{seed}", args.out / f"critic_s{seed}"
        train_proposal(_compose("train_proposal", [f"seed={seed}"]), p_dir)
        train_critic(_compose("train_critic", [f"seed={seed}"]), c_dir)
        samplers = []
        for name in () if args.no_samplers else ("mdn", "ddpm", "ibc"):
            s_dir = args.out / f"{name}_s{seed}"
            train(_compose(f"train_{name}", [f"seed={seed}"]), s_dir)
            samplers.append(f"{name}_ckpt={s_dir}/checkpoints/last.pt")
        print(f"[3/3] learned grid, seed {seed}")
        learned.append(evaluate(_compose("eval", ["experiment=learned", f"proposal_ckpt={p_dir}/checkpoints/last.pt",
                                                  f"critic_ckpt={c_dir}/checkpoints/last.pt", *samplers,
                                                  *(fig if i == 0 else ["figures.enabled=false"])]),
                                args.out / f"learned_s{seed}"))
    agg = aggregate(learned, names=[str(args.out / f"learned_s{seed}") for seed in args.seeds])
    agg["wall_seconds"] = time.perf_counter() - t0
    write_json(args.out / "summary.json", agg)
    text = "\n".join(["## Settling: analytic reproduction and learned test", "", *summary_lines(paper, agg)])
    (args.out / "summary.md").write_text(text + "\n")
    print("\n" + text + f"\n\nAll outputs under {args.out} ({agg['wall_seconds']:.0f} s). "
          f"TensorBoard: tensorboard --logdir {args.out}")


if __name__ == "__main__":
    guard(main)   # the project's errors, an unwritable --out and Ctrl-C: one line
