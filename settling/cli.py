"""Glue between the Hydra entry points and plain functions: one-line errors, help, run directories.

``preflight`` composes the config once with the compose API before ``@hydra.main`` runs and builds the
experiment's typed config (``settling.config.build``), so an unknown key (``+key=value`` included, with
the nearest real keys suggested), a badly typed value or a bad value is reported as one line naming the
key, with a non-zero exit, before anything runs. ``--help`` prints the chosen experiment's keys with
their defaults and descriptions. ``run_task`` does the same for errors raised while the task runs (a bad
checkpoint or data cache, an unwritable directory, an interrupt), and ``guard`` for plain (non-Hydra)
entry points such as ``eval/main.py``.

Exit status: 2 for bad input, 1 for a training run that cannot go on, 130 for an interrupt.
"""
from __future__ import annotations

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
from hydra.utils import get_class
from omegaconf import OmegaConf

from settling.config import CONFIG_DIR, describe, plain, suggest, yaml_comments
from settling.errors import CheckpointError, ConfigError, DataError, Interrupted, TrainingError
from settling.experiments.evaluator import experiment_class, typed

HYDRA_FLAGS = {"-m", "--multirun", "--hydra-help", "-c", "--cfg", "--info", "--version",
               "--shell-completion", "-sc", "-cd", "--config-dir", "-cp", "--config-path", "-cn", "--config-name"}
INPUT_ERRORS = (ConfigError, CheckpointError, DataError)


_REGISTERED: set[str] = set()


def register_configs(config_dir: str = CONFIG_DIR) -> None:
    """Once per process and config folder (storing a schema converts its dataclass, about 40 ms each):
    store the ``Config`` of every experiment class that a file of ``configs/experiment/`` (or ``train.yaml``) names
    by its ``_target_`` as ``schema/<class name>`` (an experiment file composes its schema first, so only the keys
    it reads exist and every one is typed), and every task's config class as ``task_schema/<name>`` (each
    ``configs/task/<name>.yaml`` composes the one of its ``_target_``)."""
    if str(Path(config_dir).resolve()) in _REGISTERED:
        return
    cs = ConfigStore.instance()
    for path in [*sorted(Path(config_dir, "experiment").glob("*.yaml")), Path(config_dir, "train.yaml")]:
        target = OmegaConf.load(path).get("_target_")
        if target:
            cls = experiment_class({"_target_": target})
            cs.store(group="schema", name=cls.name, node=cls.Config)
    for path in sorted(Path(config_dir, "task").glob("*.yaml")):
        target = OmegaConf.load(path).get("_target_")
        if target:
            cs.store(group="task_schema", name=path.stem, node=get_class(target).Config)
    _REGISTERED.add(str(Path(config_dir).resolve()))


def fail(message: str, code: int = 2):
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def _options(config_dir: str, group: str) -> list[str]:
    return sorted(f.stem for f in Path(config_dir, group).glob("*.yaml"))


def _leaf_keys(node, prefix: str = "") -> list[str]:
    out = []
    for k, v in (node.items() if isinstance(node, dict) else []):
        key = f"{prefix}{k}"
        out += _leaf_keys(v, f"{key}.") if isinstance(v, dict) and v else [key]
    return out


def _one_line(err: BaseException, config_dir: str | None = None, cfg=None) -> str:
    """The first line of each error in the chain (at most three); for an unknown group option
    (``experiment=nope``), the options there are; for an unknown key, the real keys it may mean."""
    text = str(err)
    missing = re.search(r"Could not find '([\w/]+)/([^']+)'", text)
    if missing and config_dir and Path(config_dir, missing.group(1)).is_dir():
        group, name = missing.groups()
        return f"{group}={name} does not exist; choose one of: {', '.join(_options(config_dir, group))}"
    unknown = re.search(r"Could not override '([^']+)'", text) or re.search(r"Key '([^']+)' is not in struct", text)
    if unknown and cfg is not None:
        key = unknown.group(1)
        leaves = _leaf_keys(plain(cfg))
        same = [k for k in leaves if k.split(".")[-1] == key.split(".")[-1] and k != key]
        hint = f" (did you mean {' or '.join(repr(k) for k in same[:3])}?)" if same else suggest(key, leaves)
        return f"unknown config key {key!r}{hint}; run with --help to list this experiment's keys"
    parts = []
    while err is not None and len(parts) < 3:
        line = next((ln.strip() for ln in str(err).splitlines() if ln.strip()), type(err).__name__)
        if line not in parts:
            parts.append(line)
        err = err.__cause__ or err.__context__
    return " ".join(parts)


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


def _report(err: BaseException):
    """fail() with one line for the errors the entry points translate; re-raise anything else."""
    if isinstance(err, Interrupted):
        fail(str(err), code=130)
    if isinstance(err, TrainingError):
        fail(str(err), code=1)
    if isinstance(err, INPUT_ERRORS):
        fail(str(err))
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
    except (Interrupted, TrainingError, *INPUT_ERRORS, KeyboardInterrupt, OSError) as err:
        _report(err)


def _writable_dir(path: str) -> None:
    """Create ``path`` and write a probe file there, or fail with one line naming it."""
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as err:
        fail(f"cannot write the run directory {path} ({err.strerror or err}); pass a writable hydra.run.dir")


def config_notes(config_dir: str = CONFIG_DIR):
    """notes_for(key, value): the one-line comments of the config file a model or method entry came from (the
    model file of its ``_target_``, the method file of its name)."""
    by_target = {}
    for path in Path(config_dir, "model").glob("*.yaml"):
        by_target.setdefault(OmegaConf.load(path).get("_target_"), yaml_comments(path))

    def notes_for(key: str, value) -> dict:
        name = key.rsplit(".", 1)[-1]
        if key.startswith("methods") or (isinstance(value, dict) and "label" in value):
            return yaml_comments(Path(config_dir, "method", f"{name}.yaml"))
        target = value.get("_target_") if isinstance(value, dict) else None
        return by_target.get(target, {})
    return notes_for


def group_choices(config_dir: str, config_name: str, overrides) -> list[str]:
    """'group = choice    # one of ...' for each config group the primary config picks (experiment, task,
    model, ...), the command line's choice first."""
    defaults = OmegaConf.to_container(OmegaConf.load(Path(config_dir, f"{config_name}.yaml"))).get("defaults") or []
    picked = {o.split("=", 1)[0]: o.split("=", 1)[1] for o in overrides if "=" in o}
    lines = []
    for entry in defaults:
        if not isinstance(entry, dict):
            continue
        (group, choice), = entry.items()
        if group.startswith(("/", "override")) or not Path(config_dir, group).is_dir():
            continue
        options = sorted(p.stem for p in Path(config_dir, group).glob("*.yaml"))
        lines.append(f"  {group} = {picked.get(group, choice)}    # one of {', '.join(options)}")
    return lines


def help_text(cfg, groups=()) -> str:
    """The chosen experiment's keys, their values and their one-line descriptions (after ``groups``, the
    config groups and their choices)."""
    cls = experiment_class(cfg)
    lines = [(sys.modules[cls.__module__].__doc__ or "").strip().splitlines()[0], ""]
    if groups:
        lines += ["Config groups (pick one with group=name):", "", *groups, ""]
    lines += ["Override any key as key=value. The keys, their values here, and what each one is:", ""]
    lines += describe(cls.Config, values=plain(cfg), notes_for=config_notes())
    return "\n".join(lines)


def _checked(config_dir: str, config_name: str, overrides: list, want_help: bool = False):
    """The typed config of ``config_name`` with ``overrides``; bad input exits with one line. It is composed first
    with the group choices alone (experiment=..., model=...), so that an unknown key's line can name the real keys
    it may mean; ``want_help``: print the chosen experiment's keys and exit."""
    GlobalHydra.instance().clear()
    cfg = None
    try:
        with initialize_config_dir(config_dir=config_dir, version_base="1.3"):
            groups = [o for o in overrides if "=" in o and Path(config_dir, o.split("=")[0]).is_dir()]
            cfg = compose(config_name=config_name, overrides=groups)
            cfg = compose(config_name=config_name, overrides=overrides)
        if want_help:
            print(help_text(cfg, group_choices(config_dir, config_name, groups)))
            raise SystemExit(0)
        return typed(cfg)
    except INPUT_ERRORS as err:  # our own checks name the key in front
        fail(str(err))
    except SystemExit:
        raise
    except Exception as err:  # Hydra / OmegaConf composition errors
        fail(_one_line(err, config_dir, cfg))
    finally:
        GlobalHydra.instance().clear()


def preflight(config_dir: str, config_name: str, argv=None) -> None:
    """Compose ``config_name`` with the command line's overrides and build its typed config; exit with one
    line on error; ``--help`` / ``-h``: print the keys of the chosen experiment and exit."""
    register_configs()
    argv = sys.argv[1:] if argv is None else argv
    if any(a.split("=")[0] in HYDRA_FLAGS for a in argv):
        return  # multirun sweeps and Hydra's own flags: Hydra parses them; run_task checks the keys
    want_help = any(a in ("-h", "--help") for a in argv)
    overrides = [a for a in argv if not a.lstrip("+~").startswith("hydra") and a not in ("-h", "--help")]
    _checked(config_dir, config_name, overrides, want_help)
    run_dirs = [a.split("=", 1)[1] for a in argv if a.lstrip("+").startswith("hydra.run.dir=")]
    if run_dirs and run_dirs[-1]:   # the last one wins, as in Hydra
        _writable_dir(os.path.expanduser(run_dirs[-1]))


def run_task(task: Callable, cfg):
    """Call ``task(cfg, out_dir)`` inside a Hydra job. Errors about the user's input (an unknown key,
    a bad value, a missing or mismatched checkpoint or data cache, an unwritable directory), a training
    run that went non-finite, and Ctrl-C become one line."""
    hc = HydraConfig.get()
    try:
        return task(OmegaConf.create(plain(cfg)), hc.runtime.output_dir, overrides=list(hc.overrides.task))
    except (Interrupted, TrainingError, *INPUT_ERRORS, KeyboardInterrupt, OSError) as err:
        _report(err)
