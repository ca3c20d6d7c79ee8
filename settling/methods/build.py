"""Build methods from their config specs: Hydra's ``_target_`` is the only registry.

A spec (one file under ``configs/method/``) names its class and the components it is handed:

    _target_: settling.methods.settling.Settling
    label: learned Settling (MSE + critic)
    proposal: mse          # a component by name: a trained model, 'mean' or 'analytic'
    constraint: critic
    operator: {lr: 0.03}   # overrides of the experiment's one operator config
    stream: other-method   # optional: draw from that method's random stream (the same starts), not its own

``check_method`` validates a spec before anything is trained (the class imports, the components it
names exist, the operator overrides are valid, the keywords fit the class); ``build_method`` then
resolves the named components, merges the operator overrides and calls the class with ``space``
and the rest of the spec as keywords. Errors name ``<key>.<field>`` as the user typed it.
"""
from __future__ import annotations

import inspect
from dataclasses import fields, replace
from typing import Mapping

from hydra.utils import get_class
from omegaconf import DictConfig, OmegaConf

from settling.errors import ConfigError

COMPONENT_KEYS = ("model", "proposal", "constraint", "verdict")   # spec keys whose values name components
REPORT_KEYS = ("label", "trials", "draws")   # what the experiment and its report read: no model depends on them
META_KEYS = ("_target_", "stream") + REPORT_KEYS   # not passed to the class (``stream``: set on the built method)


def plain(spec) -> dict:
    return OmegaConf.to_container(spec, resolve=True) if isinstance(spec, DictConfig) else dict(spec)


def _names(value) -> list:
    """A component key's value as a list of names: a name, or a list of names (a multi-start's samplers)."""
    return list(value) if isinstance(value, (list, tuple)) else [value]


def components_needed(spec) -> list[str]:
    """The component names a spec refers to (a null constraint refers to none)."""
    spec = plain(spec)
    return [n for k in COMPONENT_KEYS if spec.get(k) is not None for n in _names(spec[k])]


def _class(spec: dict, key: str):
    if "_target_" not in spec:
        raise ConfigError(f"{key} needs a _target_ (the method's class)")
    try:
        return get_class(spec["_target_"])
    except Exception as err:  # Hydra wraps the import error
        raise ConfigError(f"{key}._target_ {spec['_target_']!r} cannot be imported: "
                          f"{' '.join(str(err).split())[:200]}") from None


def _operator(spec: dict, operator, key: str):
    overrides = spec.get("operator") or {}
    unknown = sorted(set(overrides) - {f.name for f in fields(operator)})
    if unknown:
        raise ConfigError(f"{key}.operator has unknown keys {unknown}; the operator's keys are "
                          f"{[f.name for f in fields(operator)]}")
    try:
        return replace(operator, **overrides)
    except ConfigError as err:
        raise ConfigError(f"{key}.operator.{err}") from None


def check_method(spec, components, operator, key: str) -> None:
    """ConfigError naming ``<key>.<field>`` for a spec that cannot be built; ``components`` are the names
    that will exist (trained models, 'analytic', 'mean')."""
    spec = plain(spec)
    cls = _class(spec, key)
    for k in COMPONENT_KEYS:
        for n in _names(spec[k]) if spec.get(k) is not None else []:
            if not isinstance(n, str) or n not in components:
                raise ConfigError(f"{key}.{k} must name one of {sorted(components)} (or a list of them), got {n!r}")
    if spec.get("stream") is not None and (not isinstance(spec["stream"], str) or not spec["stream"]):
        raise ConfigError(f"{key}.stream must name a method (its draws are then that method's), got {spec['stream']!r}")
    kwargs = {k: v for k, v in spec.items() if k not in META_KEYS}
    params = inspect.signature(cls).parameters
    if "operator" in kwargs or "cfg" in params:
        kwargs.pop("operator", None)
        kwargs["cfg"] = _operator(spec, operator, key)
    try:
        inspect.signature(cls).bind(None, **kwargs)
    except TypeError as err:
        raise ConfigError(f"{key}: {err} (the keywords of {cls.__name__} are "
                          f"{[p for p in params if p not in ('self', 'space')]})") from None
    if spec.get("draws") is not None:
        v = spec["draws"]
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ConfigError(f"{key}.draws must be an integer >= 1 or null (the experiment's draws), got {v!r}")
        if "starts" in spec:
            raise ConfigError(f"{key}.draws cannot be set on a multi-start method: its N for the any-of-N is its "
                              f"starts ({spec['starts']})")
    for name in ("starts", "rounds", "sample_steps", "steps", "samples", "langevin_steps", "dfo_iters"):
        v = kwargs.get(name)
        if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v < 1):
            raise ConfigError(f"{key}.{name} must be an integer >= 1, got {v!r}")
    if kwargs.get("rounds", 1) > 1 and spec.get("verdict") is None:
        raise ConfigError(f"{key}.rounds = {kwargs['rounds']} needs a verdict: more starts are drawn where the "
                          "verdict calls none feasible")


def build_method(spec, components: Mapping[str, object], space, operator, key: str):
    """The method of ``spec``; errors name ``<key>.<field>``."""
    spec = plain(spec)
    cls = _class(spec, key)
    kwargs = {k: v for k, v in spec.items() if k not in META_KEYS}
    for k in COMPONENT_KEYS:
        if kwargs.get(k) is not None:
            for n in _names(kwargs[k]):
                if not isinstance(n, str) or n not in components:
                    raise ConfigError(f"{key}.{k} must name one of {sorted(components)} (or a list of them), "
                                      f"got {n!r}")
            resolved = [components[n] for n in _names(kwargs[k])]
            kwargs[k] = resolved if isinstance(kwargs[k], (list, tuple)) else resolved[0]
    if "operator" in kwargs or "cfg" in inspect.signature(cls).parameters:
        kwargs.pop("operator", None)
        kwargs["cfg"] = _operator(spec, operator, key)
    try:
        method = cls(space, **kwargs)
    except (TypeError, ConfigError) as err:
        raise ConfigError(f"{key}: {err}") from None
    method.stream = spec.get("stream")
    return method


def label(name: str, spec) -> str:
    return plain(spec).get("label", name)


def trials(spec):
    """How many configs of the method (its learned models and settings) were tried on validation seeds before
    this one was chosen (null: not stated)."""
    return plain(spec).get("trials")


def draws(spec, default: int) -> int:
    """How many times the experiment draws a stochastic method for the anchors' any-of-N: the spec's ``draws``,
    or the experiment's ``default`` where the spec has none."""
    v = plain(spec).get("draws")
    return default if v is None else int(v)


def check_draws(specs: Mapping, methods: Mapping, key: str) -> None:
    """ConfigError for a spec that asks for repeated draws (``draws`` > 1) of a method whose draws do not differ
    (``Method.stochastic`` False): nothing would use them."""
    for name, method in methods.items():
        v = plain(specs[name]).get("draws")
        if v is not None and v > 1 and not method.stochastic:
            raise ConfigError(f"{key}.{name}.draws is {v}, but {name} is deterministic (its draws would not differ); "
                              f"leave it null or 1")
