"""Benchmark: ``python eval/bench.py [overrides]`` is ``eval/evaluate.py experiment=bench``."""
import sys

if __name__ == "__main__":
    sys.argv.insert(1, "experiment=bench")
    from evaluate import CONFIG_DIR, check_common, main, preflight  # eval/ is the script's directory

    preflight(CONFIG_DIR, "eval", check=check_common)
    main()
