"""Train the margin-loss energy critic: ``python train/critic.py [overrides]``. See README.md."""
import hydra

from settling.cli import preflight, run_task
from settling.config import CONFIG_DIR, register_configs
from settling.training import check_train_config, train_critic

register_configs()


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="train_critic")
def main(cfg):
    return -run_task(train_critic, cfg)["heldout"].get("ranking_accuracy", 0.0)


if __name__ == "__main__":
    preflight(CONFIG_DIR, "train_critic", check=check_train_config)
    main()
