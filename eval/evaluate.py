"""Evaluate: ``python eval/evaluate.py experiment=<name> [overrides]`` (``--help`` lists the keys). See README.md."""
import hydra

from settling.cli import preflight, register_configs, run_task
from settling.config import CONFIG_DIR
from settling.experiments.evaluator import evaluate

register_configs()


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="eval")
def main(cfg):
    metrics = run_task(evaluate, cfg)
    return metrics.get("objective") if isinstance(metrics, dict) else None


if __name__ == "__main__":
    preflight(CONFIG_DIR, "eval")
    main()
