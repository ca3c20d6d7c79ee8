"""Glue between Hydra entry points and plain functions: one-line errors, run directories.

``preflight`` composes the config once with the compose API before ``@hydra.main`` runs, so an
unknown key (``+key=value`` included), a badly typed value or a bad value is reported as one line
naming the key, with a non-zero exit, instead of a multi-line Hydra report or a deep traceback.
``run_task`` does the same for errors raised while the task runs (a bad checkpoint or data cache, a
model that cannot be built from ``model.*``, an unwritable directory, an interrupt), and ``guard``
for plain (non-Hydra) entry points such as ``eval/main.py``.

Exit status: 2 for bad input, 1 for a training run that cannot go on, 130 for an interrupt.
"""
from __future__ import annotations

import dataclasses
import difflib
import errno
import os
import re
import sys
import tempfile
from pathlib import Path
from typing import Callable

from hydra import compose, initialize_config_dir
from hydra.core.config_store import ConfigStore
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from omegaconf import DictConfig, OmegaConf

from settling.config import CONFIG_DIR, register_configs
from settling.errors import CheckpointError, ConfigError, DataError, Interrupted, TrainingError

HYDRA_FLAGS = {"-m", "--multirun", "-h", "--help", "--hydra-help", "-c", "--cfg", "--info", "--version",
               "--shell-completion", "-sc", "-cd", "--config-dir", "-cp", "--config-path", "-cn", "--config-name"}
INPUT_ERRORS = (ConfigError, CheckpointError, DataError)


def fail(message: str, code: int = 2):
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def _options(config_dir: str, group: str) -> list[str]:
    return sorted(f.stem for f in Path(config_dir, group).glob("*.yaml"))


def _one_line(err: BaseException, config_dir: str | None = None) -> str:
    """The first line of each error in the chain (at most three); for an unknown group option
    (``experiment=nope``), the options there are."""
    missing = re.search(r"Could not find '([\w/]+)/([^']+)'", str(err))
    if missing and config_dir and Path(config_dir, missing.group(1)).is_dir():
        group, name = missing.groups()
        return f"{group}={name} does not exist; choose one of: {', '.join(_options(config_dir, group))}"
    parts = []
    while err is not None and len(parts) < 3:
        line = next((ln.strip() for ln in str(err).splitlines() if ln.strip()), type(err).__name__)
        if line not in parts:
            parts.append(line)
        err = err.__cause__ or err.__context__
    return " ".join(parts)


# --- keys the schema does not know (``+key=value`` adds them past Hydra's struct check) ------------
def schema_for(config_name: str, config_dir: str | None = None):
    """The structured schema (a DictConfig) that the primary config ``config_name`` is checked
    against: the first ConfigStore node its ``defaults`` list names (``eval_schema``,
    ``train_critic_schema``, ``train_demonstration_schema``, ...), else ``<config_name>_schema``;
    None if there is none."""
    register_configs()
    cs = ConfigStore.instance()
    names = []
    try:
        defaults = OmegaConf.load(Path(config_dir or CONFIG_DIR) / f"{config_name}.yaml").get("defaults") or []
        names = [d for d in defaults if isinstance(d, str) and d != "_self_"]
    except Exception:   # no such file (a config from the store only): fall back to the naming convention
        pass
    for name in [*names, f"{config_name}_schema"]:
        try:
            return cs.load(f"{name}.yaml").node
        except Exception:
            continue
    return None


def unknown_keys(cfg, schema) -> list[tuple[str, list[str]]]:
    """[(dotted key, [close schema keys])] for every key of ``cfg`` its schema does not declare.
    Only dataclass-typed nodes are checked; free-form ones (``Any``, dicts: ``runner``, ``model``)
    are left to what reads them."""
    out = []

    def walk(node, ref, prefix):
        for key in node:
            path = f"{prefix}{key}"
            if key not in ref:
                out.append((path, difflib.get_close_matches(str(key), [str(k) for k in ref], n=1, cutoff=0.6)))
                continue
            child, ref_child = node[key], ref._get_node(key)
            if (isinstance(child, dict) and isinstance(ref_child, DictConfig) and not ref_child._is_none()
                    and dataclasses.is_dataclass(OmegaConf.get_type(ref_child))):
                walk(child, ref_child, f"{path}.")

    walk(OmegaConf.to_container(cfg, resolve=False) if isinstance(cfg, DictConfig) else cfg, schema, "")
    return out


def check_known_keys(cfg, config_name: str, config_dir: str | None = None) -> None:
    """ConfigError naming every key of ``cfg`` that the schema of ``config_name`` does not declare."""
    schema = schema_for(config_name, config_dir)
    if schema is None:
        return
    bad = unknown_keys(cfg, schema)
    if bad:
        parts = [f"{k!r}" + (f" (did you mean {'.'.join(k.split('.')[:-1] + [close[0]])!r}?)" if close else "")
                 for k, close in bad]
        raise ConfigError(f"unknown config key{'s' if len(bad) > 1 else ''} {', '.join(parts)}: not in the "
                          f"{config_name} schema (settling/config.py); a '+' override cannot add keys")


# --- one line for errors raised while building or running the task ---------------------------------
def instantiate_message(err: InstantiationException, cfg=None) -> str:
    """``Error in call to target 'X': ValueError('activation must be ...') full_key: model`` ->
    ``model.activation must be ...``: the innermost cause, prefixed with the key it is about."""
    cause = err.__cause__ or err.__context__
    if isinstance(cause, INPUT_ERRORS):
        return str(cause)
    text = str(err)
    m = re.search(r"full_key:\s*(\S+)", text)
    node = m.group(1) if m else None
    msg = " ".join(str(cause).split()) if cause is not None else next(
        (ln.strip() for ln in text.splitlines() if ln.strip()), type(err).__name__)
    if node is None:
        return msg
    keys = []
    try:
        sub = OmegaConf.select(cfg, node) if cfg is not None else None
        keys = [str(k) for k in sub.keys()] if isinstance(sub, DictConfig) else []
    except Exception:
        pass
    first = re.split(r"\W+", msg.strip(), maxsplit=1)[0] if msg.strip() else ""
    if first in keys:
        return f"{node}.{msg}"
    named = [k for k in keys if not k.startswith("_") and re.search(rf"\b{re.escape(k)}\b", msg)]
    if len(named) == 1:
        return f"{node}.{named[0]}: {msg}"
    return f"{node}: {msg}"


def os_message(err: OSError) -> str:
    """One line naming the path of an OSError (and what to do when it is not writable)."""
    what = err.strerror or " ".join(str(err).split()) or type(err).__name__
    if err.filename is None:
        return what
    target = f"{err.filename} -> {err.filename2}" if err.filename2 is not None else f"{err.filename}"
    if isinstance(err, PermissionError) or err.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        return f"cannot write {target} ({what}); choose a writable directory"
    if err.errno == errno.ENOSPC:
        return f"cannot write {target} ({what}); free some space or choose another directory"
    return f"{target}: {what}"


def _report(err: BaseException, cfg=None):
    """fail() with one line for the errors the entry points translate; re-raise anything else."""
    if isinstance(err, Interrupted):
        fail(str(err), code=130)
    if isinstance(err, TrainingError):
        fail(str(err), code=1)
    if isinstance(err, INPUT_ERRORS):
        fail(str(err))
    if isinstance(err, InstantiationException):
        fail(instantiate_message(err, cfg))
    if isinstance(err, KeyboardInterrupt):
        fail("interrupted", code=130)
    if isinstance(err, OSError):
        fail(os_message(err))
    raise err


def guard(main: Callable, *args, **kwargs):
    """Run a plain entry point (``eval/main.py``): the project's errors, an unwritable path and
    Ctrl-C become one ``error:`` line instead of a traceback."""
    try:
        return main(*args, **kwargs)
    except (Interrupted, TrainingError, *INPUT_ERRORS, InstantiationException, KeyboardInterrupt, OSError) as err:
        _report(err)


def _writable_dir(path: str) -> None:
    """Create ``path`` and write a probe file there, or fail with one line naming it."""
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as err:
        fail(f"cannot write the run directory {path} ({err.strerror or err}); pass a writable hydra.run.dir")


def preflight(config_dir: str, config_name: str, check: Callable | None = None, argv=None) -> None:
    """Compose ``config_name`` with the command line's overrides; exit with one line on error."""
    register_configs()
    argv = sys.argv[1:] if argv is None else argv
    if any(a.split("=")[0] in HYDRA_FLAGS for a in argv):
        return  # multirun sweeps and Hydra's own flags: Hydra parses them; run_task checks the keys
    overrides = [a for a in argv if not a.lstrip("+~").startswith("hydra")]
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=config_dir, version_base="1.3"):
            cfg = compose(config_name=config_name, overrides=overrides)
        check_known_keys(cfg, config_name, config_dir)
        if check is not None:
            check(cfg)
    except ValueError as err:  # our own checks raise ValueError (ConfigError) with the key in front
        fail(str(err))
    except Exception as err:  # Hydra / OmegaConf composition errors
        fail(_one_line(err, config_dir))
    finally:
        GlobalHydra.instance().clear()
    run_dirs = [a.split("=", 1)[1] for a in argv if a.lstrip("+").startswith("hydra.run.dir=")]
    if run_dirs and run_dirs[-1]:   # the last one wins, as in Hydra
        run_dir = run_dirs[-1]
        _writable_dir(os.path.expanduser(run_dir))


def run_task(task: Callable, cfg):
    """Call ``task(cfg, out_dir)`` inside a Hydra job. Errors about the user's input (an unknown key,
    a bad value, a missing or mismatched checkpoint or data cache, a model ``model.*`` cannot build,
    an unwritable directory), a training run that went non-finite, and Ctrl-C become one line."""
    hc = HydraConfig.get()
    out_dir = hc.runtime.output_dir
    try:
        check_known_keys(cfg, hc.job.config_name)
        return task(cfg, out_dir)
    except (Interrupted, TrainingError, *INPUT_ERRORS, InstantiationException, KeyboardInterrupt, OSError) as err:
        _report(err, cfg)
