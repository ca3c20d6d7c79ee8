"""Glue between Hydra entry points and plain functions: one-line errors, run directories.

``preflight`` composes the config once with the compose API before ``@hydra.main`` runs, so an
unknown key, a badly typed value or a bad value is reported as one line naming the key, with a
non-zero exit, instead of a multi-line Hydra report or a deep traceback.
"""
from __future__ import annotations

import sys
from typing import Callable

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig

from settling.config import register_configs
from settling.errors import CheckpointError, ConfigError, DataError, TrainingError

HYDRA_FLAGS = {"-m", "--multirun", "-h", "--help", "--hydra-help", "-c", "--cfg", "--info", "--version",
               "--shell-completion", "-sc", "-cd", "--config-dir", "-cp", "--config-path", "-cn", "--config-name"}


def fail(message: str, code: int = 2):
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def _one_line(err: BaseException) -> str:
    parts = []
    while err is not None and len(parts) < 3:
        line = next((ln.strip() for ln in str(err).splitlines() if ln.strip()), type(err).__name__)
        if line not in parts:
            parts.append(line)
        err = err.__cause__ or err.__context__
    return " ".join(parts)


def preflight(config_dir: str, config_name: str, check: Callable | None = None, argv=None) -> None:
    """Compose ``config_name`` with the command line's overrides; exit with one line on error."""
    register_configs()
    argv = sys.argv[1:] if argv is None else argv
    if any(a.split("=")[0] in HYDRA_FLAGS for a in argv):
        return  # multirun sweeps and Hydra's own flags: Hydra parses and reports those itself
    overrides = [a for a in argv if not a.lstrip("+~").startswith("hydra")]
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=config_dir, version_base="1.3"):
            cfg = compose(config_name=config_name, overrides=overrides)
        if check is not None:
            check(cfg)
    except ValueError as err:  # our own checks raise ValueError (ConfigError) with the key in front
        fail(str(err))
    except Exception as err:  # Hydra / OmegaConf composition errors
        fail(_one_line(err))
    finally:
        GlobalHydra.instance().clear()


def run_task(task: Callable, cfg):
    """Call ``task(cfg, out_dir)`` inside a Hydra job. Errors about the user's input (a bad value, a
    missing or mismatched checkpoint, a training run that went non-finite) become one line."""
    out_dir = HydraConfig.get().runtime.output_dir
    try:
        return task(cfg, out_dir)
    except (ConfigError, CheckpointError, DataError, FileNotFoundError) as err:
        fail(str(err))
    except TrainingError as err:
        fail(str(err), code=1)
