"""Train the MLP proposal: ``python train/proposal.py [overrides]``. See README.md."""
import hydra

from settling.cli import preflight, run_task
from settling.config import CONFIG_DIR, register_configs
from settling.training import check_train_config, train_proposal

register_configs()


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="train_proposal")
def main(cfg):
    return run_task(train_proposal, cfg)["heldout"].get("mse")


if __name__ == "__main__":
    preflight(CONFIG_DIR, "train_proposal", check=check_train_config)
    main()
