"""Train any model: ``python train/train.py model=<proposal|critic|mdn|ddpm|ibc> [overrides]``.

``model=NAME`` picks the config ``configs/train_NAME.yaml``; every other argument is a Hydra
override of it. ``train/proposal.py`` and ``train/critic.py`` are this with the model fixed.
"""
import sys

import hydra

from settling.cli import fail, preflight, run_task
from settling.config import CONFIG_DIR, register_configs
from settling.training import check_train_config, train

MODELS = ("proposal", "critic", "mdn", "ddpm", "ibc")
register_configs()


def pick_model(argv: list[str]) -> str:
    """Remove ``model=NAME`` from ``argv`` and return the config name it selects."""
    chosen = [a for a in argv if a.startswith("model=")]
    if len(chosen) != 1:
        fail(f"pass exactly one model=<{'|'.join(MODELS)}>, got {chosen or 'none'}")
    name = chosen[0].split("=", 1)[1]
    if name not in MODELS:
        fail(f"model must be one of {', '.join(MODELS)}, got {name!r}")
    argv.remove(chosen[0])
    return f"train_{name}"


if __name__ == "__main__":
    config_name = pick_model(sys.argv)
    preflight(CONFIG_DIR, config_name, check=check_train_config)
    hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name=config_name)(lambda cfg: run_task(train, cfg))()
