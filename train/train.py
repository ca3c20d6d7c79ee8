"""Train any model on any task: ``python train/train.py task=<task> model=<model> [overrides]``.

``task`` is a file of ``configs/task/``, ``model`` one of ``configs/model/``; ``trainer.*`` sets the loop
(``--help`` lists every key). The run lands in ``runs/train/<task>_<model>/<time>/``; its
``checkpoints/last.pt`` carries the model's config, so an evaluation loads it with
``models.<name>.checkpoint=<that run directory>``.
"""
import hydra

from settling.cli import preflight, register_configs, run_task
from settling.config import CONFIG_DIR
from settling.experiments.evaluator import evaluate

register_configs()


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="train")
def main(cfg):
    return run_task(evaluate, cfg)


if __name__ == "__main__":
    preflight(CONFIG_DIR, "train")
    main()
