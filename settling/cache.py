"""The project's one data cache: files that record their own spec and a checksum of their contents.

``cached(path, spec, build, key=...)`` returns the dict stored at ``path`` when the file is readable,
records exactly ``spec`` and its contents still match the checksum it was written with; otherwise
it prints one ``warning:`` line naming the file and the problem, calls ``build()`` and stores the
result (atomically, under a temporary name unique to the process, so concurrent builders never
clobber each other). Everything cached here is generated deterministically from ``spec``, so a
rebuild gives the data the file should have held.

A cache file is a ``torch.save``'d dict: the builder's keys, plus

- ``spec``: what the file was built from (the caller's spec, compared key by key on load);
- ``checksum``: ``"sha256:<hex>"`` over every key but itself, in a canonical order: each tensor's
  dtype, shape and raw bytes, each number, string and container (``checksum(data)``).

Files are read with ``torch.load(weights_only=True)``: a cache holds tensors, numbers, strings and
containers only, and nothing in it is executed. A directory that cannot be written is a
``DataError`` naming the path and the config key that sets it.
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from settling.errors import DataError

RESERVED = ("spec", "checksum")


def _feed(h, obj) -> None:
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)};".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        h.update(f"A{a.dtype.str}{a.shape};".encode())
        h.update(a.tobytes())
    elif isinstance(obj, dict):
        h.update(f"D{len(obj)};".encode())
        for k in sorted(obj, key=str):
            _feed(h, str(k))
            _feed(h, obj[k])
    elif isinstance(obj, (list, tuple)):
        h.update(f"L{len(obj)};".encode())
        for v in obj:
            _feed(h, v)
    elif obj is None:
        h.update(b"N;")
    elif isinstance(obj, (bool, np.bool_)):
        h.update(b"B1;" if obj else b"B0;")
    elif isinstance(obj, (int, np.integer)):
        h.update(f"I{int(obj)};".encode())
    elif isinstance(obj, (float, np.floating)):
        h.update(f"F{float(obj).hex()};".encode())
    elif isinstance(obj, str):
        b = obj.encode()
        h.update(f"S{len(b)};".encode())
        h.update(b)
    else:
        raise TypeError(f"cannot checksum a {type(obj).__name__} in a data cache")


def spec_digest(spec: dict) -> str:
    """16 hex digits of the sha256 of ``spec`` as sorted JSON: what names a cache file after everything that decides
    its contents."""
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


def checksum(data: dict) -> str:
    """sha256 over every entry of ``data`` except ``checksum`` itself (tensors by dtype, shape, bytes)."""
    h = hashlib.sha256()
    _feed(h, {k: v for k, v in data.items() if k != "checksum"})
    return "sha256:" + h.hexdigest()


def _first_difference(recorded, expected, where: str = "") -> str | None:
    if isinstance(recorded, dict) and isinstance(expected, dict):
        for k in sorted(set(recorded) | set(expected), key=str):
            key = f"{where}.{k}" if where else str(k)
            if k not in recorded:
                return f"{key} is missing"
            if k not in expected:
                return f"{key} is not expected"
            diff = _first_difference(recorded[k], expected[k], key)
            if diff:
                return diff
        return None
    if recorded != expected:
        return f"{where or 'spec'}={recorded!r}, expected {expected!r}"
    return None


def inspect(path, spec: dict) -> tuple[dict | None, str | None]:
    """(data, None) if ``path`` is a valid cache for ``spec``, else (None, what is wrong)."""
    path = Path(path)
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:   # empty, truncated, random bytes, a pickle of arbitrary objects, ...
        if path.is_file() and path.stat().st_size == 0:
            return None, "is empty"
        what = " ".join(str(err).split()).split(". ")[0][:120]
        return None, f"is unreadable ({type(err).__name__}{': ' + what if what else ''})"
    if not isinstance(data, dict):
        return None, f"holds a {type(data).__name__}, not a cache dict"
    if "checksum" not in data or "spec" not in data:
        return None, "has no recorded " + ("checksum" if "checksum" not in data else "spec") + " (an older or foreign file)"
    diff = _first_difference(data["spec"], spec)
    if diff:
        return None, f"was built from another spec ({diff})"
    try:
        actual = checksum(data)
    except TypeError as err:
        return None, f"holds unexpected contents ({err})"
    if actual != data["checksum"]:
        return None, "does not match its recorded checksum (its contents were changed or damaged)"
    return data, None


def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr, flush=True)


def _remove_stale_temps(path: Path) -> None:
    """Delete the temp files a killed builder of ``path`` left (``.<name>.<pid>.<hex>.tmp`` of a pid not running)."""
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            pid = int(tmp.name[len(path.name) + 2:].split(".")[0])
            os.kill(pid, 0)
        except ProcessLookupError:
            tmp.unlink(missing_ok=True)
        except (ValueError, PermissionError, OSError):
            continue


def cached(path, spec: dict, build: Callable[[], dict], *, key: str = "data.cache_dir",
           rebuild_invalid: bool = True) -> dict:
    """The data cached at ``path`` for ``spec``, or ``build()`` (then stored there).

    An unreadable or mismatched file is named in a one-line warning and rebuilt, or, with
    ``rebuild_invalid=False``, refused with a ``DataError`` that says how to rebuild it. ``key`` is
    the config key that sets the cache directory (named when the directory cannot be written).
    """
    path = Path(path)
    if path.exists():
        data, problem = inspect(path, spec)
        if problem is None:
            return data
        if not rebuild_invalid:
            raise DataError(f"data cache {path} {problem}; delete it to rebuild it from the config")
        _warn(f"data cache {path} {problem}; rebuilding it")
    elif path.is_symlink():   # a dangling link: os.replace would replace the link itself
        _warn(f"data cache {path} is a broken link; rebuilding it")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_temps(path)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp")
        fh = open(tmp, "wb")   # before building: a directory we cannot write fails now, not after the build
    except OSError as err:
        raise DataError(f"cannot write the data cache {path}: {err.strerror or err} "
                        f"({err.filename or path.parent}); set {key} to a writable directory") from None
    try:
        with fh:
            data = build()
            for k in RESERVED:
                if k in data:
                    raise ValueError(f"a cache builder must not return the reserved key {k!r}")
            data["spec"] = spec
            data["checksum"] = checksum(data)
            try:
                torch.save(data, fh)
            except OSError as err:
                raise DataError(f"cannot write the data cache {path}: {err.strerror or err}; "
                                f"set {key} to a writable directory with free space") from None
        try:
            os.replace(tmp, path)
        except OSError as err:
            raise DataError(f"cannot write the data cache {path}: {err.strerror or err}; "
                            f"set {key} to a writable directory") from None
    finally:
        if tmp.exists():
            tmp.unlink()
    return data
