"""Build methods from their config specs: Hydra's ``_target_`` is the only registry.

A spec (one file under ``configs/method/``) names its class and the components it is handed:

    _target_: settling.methods.settling.Settling
    label: learned Settling (MSE + critic)
    proposal: mse          # a component by name: a trained model, 'mean' or 'analytic'
    constraint: critic
    operator: {lr: 0.03}   # overrides of the experiment's one operator config

``build_method(spec, components, space, operator)`` resolves the named components, merges the
operator overrides, and calls the class with ``space`` and the rest of the spec as keywords.
"""
from __future__ import annotations

import inspect
from dataclasses import replace
from typing import Mapping

from hydra.utils import get_class
from omegaconf import DictConfig, OmegaConf

from settling.errors import ConfigError

COMPONENT_KEYS = ("model", "proposal", "constraint")   # spec keys whose values name components
META_KEYS = ("_target_", "label")


def _plain(spec) -> dict:
    return OmegaConf.to_container(spec, resolve=True) if isinstance(spec, DictConfig) else dict(spec)


def components_needed(spec) -> list[str]:
    """The component names a spec refers to (a null constraint refers to none)."""
    spec = _plain(spec)
    return [spec[k] for k in COMPONENT_KEYS if spec.get(k) is not None]


def build_method(name: str, spec, components: Mapping[str, object], space, operator):
    """The method of ``spec``; errors name ``methods.<name>``."""
    spec = _plain(spec)
    if "_target_" not in spec:
        raise ConfigError(f"methods.{name} needs a _target_ (the method's class)")
    try:
        cls = get_class(spec["_target_"])
    except Exception as err:  # Hydra wraps the import error
        raise ConfigError(f"methods.{name}._target_ {spec['_target_']!r} cannot be imported: {err}") from None
    kwargs = {k: v for k, v in spec.items() if k not in META_KEYS}
    for key in COMPONENT_KEYS:
        if key in kwargs and kwargs[key] is not None:
            if kwargs[key] not in components:
                raise ConfigError(f"methods.{name}.{key} must name one of {sorted(components)}, got {kwargs[key]!r}")
            kwargs[key] = components[kwargs[key]]
    if "operator" in kwargs or "cfg" in inspect.signature(cls).parameters:
        overrides = kwargs.pop("operator", None) or {}
        unknown = sorted(set(overrides) - set(operator.__dataclass_fields__))
        if unknown:
            raise ConfigError(f"methods.{name}.operator has unknown keys {unknown}")
        kwargs["cfg"] = replace(operator, **overrides)
    try:
        return cls(space, **kwargs)
    except TypeError as err:
        raise ConfigError(f"methods.{name}: {err}") from None


def label(name: str, spec) -> str:
    return _plain(spec).get("label", name)
