"""Strict JSON output: ``write_json(path, obj)``, atomic, with no bare NaN or Infinity.

JSON has no NaN or Infinity; Python's ``json`` writes them as bare ``NaN`` / ``Infinity`` tokens,
which strict parsers (``jq``, JavaScript, ``json.loads(..., parse_constant=...)``) reject. Here
every non-finite float becomes ``null`` and its place is listed under the top-level key
``"nonfinite"`` as ``{"path.to.key": "nan" | "inf" | "-inf"}``, so a reader can tell a missing
value from a diverged one. Imports nothing from the project.
"""
from __future__ import annotations

import json
import math
import os
from contextlib import contextmanager
from pathlib import Path

NONFINITE_KEY = "nonfinite"


def _plain(o):
    """Tensors, numpy values and paths as plain Python; anything else unknown is an error."""
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "tolist") and callable(o.tolist):      # torch.Tensor, numpy arrays and scalars
        return o.tolist()
    if isinstance(o, (set, frozenset)):
        return sorted(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _finite(obj, where: str, found: dict):
    """A copy of ``obj`` with non-finite floats replaced by None; their paths go into ``found``."""
    if isinstance(obj, bool) or obj is None or isinstance(obj, (int, str)):
        return obj
    if isinstance(obj, float):
        if math.isfinite(obj):
            return obj
        found[where or "."] = "nan" if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
        return None
    if isinstance(obj, dict):
        return {k: _finite(v, f"{where}.{k}" if where else str(k), found) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v, f"{where}[{i}]", found) for i, v in enumerate(obj)]
    return _finite(_plain(obj), where, found)


def to_strict_json(obj) -> tuple[object, dict]:
    """(a JSON-ready copy of ``obj`` with every non-finite float replaced by None, {path: kind})."""
    found: dict = {}
    return _finite(obj, "", found), found


def dumps(obj) -> str:
    clean, found = to_strict_json(obj)
    if found:
        if not isinstance(clean, dict):
            raise ValueError(f"non-finite values at {sorted(found)} and no top-level dict to flag them in")
        prior = clean.get(NONFINITE_KEY)
        clean[NONFINITE_KEY] = {**(prior if isinstance(prior, dict) else {}), **found}
    return json.dumps(clean, indent=2, sort_keys=False, allow_nan=False) + "\n"


def write_json(path, obj) -> Path:
    """Write ``obj`` to ``path`` as strict JSON, atomically (a temp file unique to this process,
    then os.replace). Non-finite floats are written as null and listed under ``"nonfinite"``."""
    path, text = Path(path), dumps(obj)
    with replaced(path) as tmp:
        tmp.write_text(text)
    return path


def save_tensors(obj, path) -> Path:
    """``torch.save(obj, path)`` atomically (a temp file unique to this process, then os.replace): a reader, or a
    second run, never sees half a file."""
    import torch
    with replaced(Path(path)) as tmp:
        torch.save(obj, tmp)
    return Path(path)


@contextmanager
def replaced(path: Path, suffix: str = ".tmp"):
    """A temporary path beside ``path``, ``.<name>.<pid>.<hex><suffix>`` (unique to this process and call), for the
    block to write; moved onto ``path`` (os.replace) when the block ends without error, so a reader never sees half
    a file, and removed in any case."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}{suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


class DirectoryLock:
    """Holds ``<directory>/.lock`` (an exclusive flock) while in use, so that a second process writing the same
    directory is refused at once, with ``message`` (formatted with ``pid``, the holder's), instead of racing on its
    files. The lock goes with the process: a killed run leaves none behind. No flock (not POSIX): no lock."""

    def __init__(self, directory, message: str, error=RuntimeError):
        self.path, self.message, self.error, self.fh = Path(directory) / ".lock", message, error, None

    def __enter__(self) -> "DirectoryLock":
        try:
            import fcntl
        except ImportError:
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fh = open(self.path, "a+")
        try:
            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.fh.seek(0)
            owner = self.fh.read().strip() or "?"
            self.fh.close()
            self.fh = None
            raise self.error(self.message.format(pid=owner)) from None
        self.fh.seek(0)
        self.fh.truncate()
        self.fh.write(f"{os.getpid()}\n")
        self.fh.flush()
        return self

    def __exit__(self, *exc):
        if self.fh is not None:
            self.fh.close()      # closing releases the flock
        return False
