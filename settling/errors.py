"""The project's error types and its one value-check helper. Imports nothing from the project.

Each error is about the user's input and is printed by the entry points as one line:

- ``ConfigError``: a bad config value (``require`` raises it, naming the key);
- ``CheckpointError``: a missing, unreadable or mismatched checkpoint;
- ``DataError``: a missing, unreadable or mismatched data cache file;
- ``TrainingError``: a training run that went non-finite or was stopped;
- ``Interrupted``: a run stopped by the user (Ctrl-C); the entry points exit with status 130;
- ``Unsupported``: a method that cannot represent these contexts (a flat model built for 6 obstacle
  slots, asked about 10): the harness reports the method as n/a with this reason.
"""
from __future__ import annotations


class ConfigError(ValueError):
    """A bad config value. The CLI prints it as one line and exits non-zero."""


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable, or does not match what the caller expects."""


class DataError(ValueError):
    """A data cache file that is unreadable or does not match its spec."""


class TrainingError(RuntimeError):
    """A training run that cannot go on (a non-finite loss or gradient, an interrupt)."""


class Interrupted(TrainingError):
    """A run stopped by SIGINT. The message says at which step and how to resume."""


class Unsupported(ValueError):
    """A method or model that cannot take these inputs by construction (not a bug, not bad input)."""


def require(ok: bool, key: str, rule: str, value) -> None:
    """Raise ConfigError('<key> must be <rule>, got <value>') unless ``ok``."""
    if not ok:
        raise ConfigError(f"{key} must be {rule}, got {value!r}")
