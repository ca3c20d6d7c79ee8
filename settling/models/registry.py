"""The package's model classes by name: the only way a config read from a checkpoint becomes a model.

A checkpoint is data (see ``settling.learning.checkpoints``), and its model config names a class by its
``_target_``. ``build_from_checkpoint_config`` builds that config only when every ``_target_`` in it, nested ones
included, names a subclass of ``Model`` defined in one of this package's model modules:

- every module of ``settling.models``;
- a task's own models: the module ``settling.tasks.<task>.critic`` of any task folder that has one (the Panda's
  critic, the planar arm's). A task that defines a model of its own puts it there; nothing is listed by hand (a
  test checks that no model class of the package is left out).

Any other target (``os.system``, ``shutil.copyfile``, ``torch.save``, a function of this package) is refused in
one line that names it, before anything is imported or called. Hydra's other special keys (``_args_``,
``_partial_``, ...) are refused too: the classes are called with keyword arguments alone.
"""
from __future__ import annotations

import importlib
import pkgutil
from pathlib import Path
from typing import Any, Dict

from settling.errors import CheckpointError
from settling.models.base import Model

TASK_MODEL_MODULE = "critic"     # a task's own models live in settling/tasks/<task>/critic.py


def model_modules() -> tuple[str, ...]:
    """The names of the modules that may define model classes (found on disk: none of them imported here)."""
    import settling.models as models
    import settling.tasks as tasks
    own = tuple(f"settling.models.{m.name}" for m in pkgutil.iter_modules(models.__path__) if m.name != "registry")
    task = tuple(f"settling.tasks.{t.name}.{TASK_MODEL_MODULE}" for t in pkgutil.iter_modules(tasks.__path__)
                 if t.ispkg and (Path(tasks.__path__[0]) / t.name / f"{TASK_MODEL_MODULE}.py").is_file())
    return own + task


def _subclasses(cls: type):
    for sub in cls.__subclasses__():
        yield sub
        yield from _subclasses(sub)


def model_class(target, where: str) -> type:
    """The model class ``target`` names ('settling.models.proposal.MLPProposal'), or one CheckpointError line
    naming it. Only the package's model modules are ever imported, and only to look the name up."""
    if not isinstance(target, str):
        raise CheckpointError(f"{where}: _target_ {target!r} is not a class name; refused")
    module, _, name = target.rpartition(".")
    if module not in model_modules():
        raise CheckpointError(f"{where}: _target_ {target!r} is not a model class of this package; refused "
                              f"(nothing was imported or called)")
    try:
        mod = importlib.import_module(module)
    except ImportError as err:      # a task's model whose optional dependencies are not installed
        raise CheckpointError(f"{where}: _target_ {target!r} needs a package that is not installed ({err}); "
                              f"install the task's extra (pip install -e \".[<task>]\")") from None
    cls = getattr(mod, name, None)
    if not (isinstance(cls, type) and issubclass(cls, Model) and cls.__module__ == module):
        raise CheckpointError(f"{where}: _target_ {target!r} is not a model class of this package; refused "
                              f"(nothing was called)")
    return cls


def check_targets(cfg, where: str) -> None:
    """CheckpointError naming the first ``_target_`` in ``cfg`` (at any depth) that is not a model class of the
    package, or the first of Hydra's other special keys; nothing is built."""
    if isinstance(cfg, dict):
        for key, value in cfg.items():
            if key == "_target_":
                model_class(value, where)
            elif isinstance(key, str) and key.startswith("_") and key.endswith("_"):
                raise CheckpointError(f"{where}: the model config holds the key {key!r}; only _target_ and the "
                                      f"class's own arguments are allowed; refused")
            else:
                check_targets(value, f"{where}.{key}")
    elif isinstance(cfg, (list, tuple)):
        for i, value in enumerate(cfg):
            check_targets(value, f"{where}[{i}]")


def _build(cfg: Any, where: str):
    if isinstance(cfg, dict):
        kwargs = {k: _build(v, f"{where}.{k}") for k, v in cfg.items() if k != "_target_"}
        return model_class(cfg["_target_"], where)(**kwargs) if "_target_" in cfg else kwargs
    if isinstance(cfg, list):
        return [_build(v, f"{where}[{i}]") for i, v in enumerate(cfg)]
    if isinstance(cfg, tuple):
        return tuple(_build(v, f"{where}[{i}]") for i, v in enumerate(cfg))
    return cfg


def check_model_config(cfg: Dict[str, Any], where: str, expect: type | None = None) -> type:
    """The class a checkpoint's model config builds, once every ``_target_`` in it is checked (``check_targets``)
    and the class is a subclass of ``expect`` (if given); nothing is built."""
    if not isinstance(cfg, dict) or "_target_" not in cfg:
        raise CheckpointError(f"{where}: the model config is not a dict with a _target_; refused")
    check_targets(cfg, where)
    cls = model_class(cfg["_target_"], where)
    if expect is not None and not issubclass(cls, expect):
        raise CheckpointError(f"{where} holds a {cls.__name__}, but a {expect.__name__} was expected")
    return cls


def build_from_checkpoint_config(cfg: Dict[str, Any], where: str, expect: type | None = None):
    """The model that ``cfg`` (a checkpoint's model config) describes, built by its class's constructor with
    keyword arguments, after ``check_model_config``."""
    cls = check_model_config(cfg, where, expect)
    try:
        return _build(cfg, where)
    except CheckpointError:
        raise
    except Exception as err:     # a size or key the class refuses: the config was edited or is from another version
        raise CheckpointError(f"{where}: the model config it carries does not build a {cls.__name__} "
                              f"({type(err).__name__}: {' '.join(str(err).split())[:300]})") from None
