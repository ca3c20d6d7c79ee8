"""Benchmark: ``python eval/bench.py [overrides]`` is ``eval/evaluate.py experiment=bench``."""
import sys

import hydra

from settling.cli import fail, preflight, register_configs, run_task
from settling.config import CONFIG_DIR
from settling.experiments.evaluator import evaluate

register_configs()


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="eval")
def main(cfg):
    run_task(evaluate, cfg)


if __name__ == "__main__":
    if any(a.lstrip("+~").startswith("experiment=") for a in sys.argv[1:]):
        fail("eval/bench.py always runs experiment=bench; for another experiment use eval/evaluate.py experiment=<name>")
    sys.argv.insert(1, "experiment=bench")
    preflight(CONFIG_DIR, "eval")
    main()
