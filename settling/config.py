"""Typed configs: every block of an experiment is a dataclass that checks its own values.

``build(Schema, cfg)`` turns a composed Hydra config (or a plain dict) into the dataclass ``Schema``,
recursively: an unknown key is an error that names it and suggests the nearest real ones, a value
of the wrong type is an error naming its full key, and each dataclass's ``__post_init__`` checks its
values, its errors prefixed with the key path (``operator.lr must be > 0, got -1``). Nothing runs
before the whole config is built, so a bad value never costs minutes of work.

``describe(Schema)`` lists every key with its default and the one-line comment beside its field (what
``--help`` prints).
"""
from __future__ import annotations

import dataclasses
import difflib
import inspect
import json
import re
import typing
from pathlib import Path
from typing import Any, Optional, Union

from omegaconf import DictConfig, ListConfig, OmegaConf

from settling.errors import ConfigError

# The repository's configs/ (the package is installed editable from the repository).
CONFIG_DIR = str(Path(__file__).resolve().parents[1] / "configs")


def plain(node) -> Any:
    """A resolved plain-Python copy of a DictConfig / ListConfig (anything else is returned as it is)."""
    if isinstance(node, (DictConfig, ListConfig)):
        return OmegaConf.to_container(node, resolve=True)
    return node


def join(*parts) -> str:
    """The dotted key of ``parts``, empty parts left out: join("models", "mse", "trainer") = "models.mse.trainer"."""
    return ".".join(str(p) for p in parts if p not in ("", None))


_join = join


def suggest(key: str, known) -> str:
    close = difflib.get_close_matches(str(key), [str(k) for k in known], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _convert(t, value, path: str):
    """``value`` as type ``t`` (a dataclass, Optional, List, Dict, a scalar type or Any), or ConfigError."""
    origin, args = typing.get_origin(t), typing.get_args(t)
    if t is Any or t is object:
        return value
    if origin is Union:                                     # Optional[X]
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(inner[0], value, path) if len(inner) == 1 else value
    if dataclasses.is_dataclass(t):
        return build(t, value, path)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path} must be a list, got {value!r}")
        item = args[0] if args else Any
        return [_convert(item, v, f"{path}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{path} must be a mapping, got {value!r}")
        item = args[1] if len(args) == 2 else Any
        return {k: _convert(item, v, _join(path, k)) for k, v in value.items()}
    if t is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path} must be true or false, got {value!r}")
        return value
    if t is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path} must be an integer, got {value!r}")
        return value
    if t is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path} must be a number, got {value!r}")
        return float(value)
    if t is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path} must be a string, got {value!r}")
        return value
    return value


def build(cls, node, path: str = ""):
    """The dataclass ``cls`` built from ``node`` (a DictConfig, a dict, or already a ``cls``)."""
    if isinstance(node, cls):
        return node
    data = plain(node)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path or 'the config'} must be a mapping of {cls.__name__}'s keys, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = [k for k in data if k not in names]
    if unknown:
        k = unknown[0]
        raise ConfigError(f"unknown config key {_join(path, k)!r}{suggest(k, names)}; the keys of "
                          f"{path or 'the config'} are {names}")
    kwargs = {k: _convert(hints[k], v, _join(path, k)) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise ConfigError(f"{path}.{err}" if path else str(err)) from None


def to_dict(obj) -> Any:
    """A dataclass tree as plain dicts (what metrics.json records)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    return obj


# --- descriptions for --help --------------------------------------------------------------------------
_COMMENT = re.compile(r"^\s+(\w+)\s*:[^#]*#\s*(.+)$")


def field_comments(cls) -> dict:
    """{field: the comment on its line in the class body} (the one-line description of each key)."""
    out = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = inspect.getsource(klass)
        except (OSError, TypeError):
            continue
        for line in source.splitlines():
            m = _COMMENT.match(line)
            if m:
                out[m.group(1)] = m.group(2).strip()
    return out


def _scalar(v) -> str:
    """A value as it is typed on the command line (YAML: null, true, [1, 2])."""
    v = to_dict(v)
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return "null" if v is None else str(v).lower() if isinstance(v, bool) else str(v)


_YAML_COMMENT = re.compile(r"^\s*(\w+)\s*:[^#]*#\s*(.+)$")


def yaml_comments(path) -> dict:
    """{key: the comment on its line} of a YAML config file."""
    try:
        return {m.group(1): m.group(2).strip() for m in map(_YAML_COMMENT.match, Path(path).read_text().splitlines()) if m}
    except OSError:
        return {}


def _leaves(prefix: str, value, notes: dict) -> list[str]:
    if isinstance(value, dict) and value:
        return [ln for k, v in value.items() for ln in _leaves(join(prefix, k), v, notes)]
    note = notes.get(prefix.rsplit(".", 1)[-1], "")
    return [f"  {prefix} = {_scalar(value)}" + (f"    # {note}" if note else "")]


def describe(cls, prefix: str = "", values: Optional[dict] = None, notes_for=None) -> list[str]:
    """``key = value  # description`` for every leaf key of the dataclass ``cls`` (its defaults, or ``values``).
    A mapping field lists its entries' keys; ``notes_for(key, value) -> {leaf: description}`` describes the
    entries of a free-form mapping (a model's or a method's config)."""
    lines, notes = [], field_comments(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = join(prefix, f.name)
        v = values.get(f.name) if isinstance(values, dict) and f.name in values else (
            f.default if f.default is not dataclasses.MISSING else
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        t = hints.get(f.name)
        if dataclasses.is_dataclass(t):
            lines += describe(t, key, to_dict(v) if v is not None else None, notes_for)
            continue
        args = typing.get_args(t)
        if typing.get_origin(t) is dict and len(args) == 2 and isinstance(v, dict):
            for name, entry in v.items():
                if dataclasses.is_dataclass(args[1]):
                    lines += describe(args[1], join(key, name), to_dict(entry), notes_for)
                else:
                    lines += _leaves(join(key, name), to_dict(entry), notes_for(key, entry) if notes_for else {})
            continue
        if isinstance(v, dict) and v and notes_for is not None:           # a free-form config: a model's
            lines += _leaves(key, to_dict(v), notes_for(key, v))
            continue
        note = notes.get(f.name, "")
        lines.append(f"  {key} = {_scalar(v)}" + (f"    # {note}" if note else ""))
    return lines
