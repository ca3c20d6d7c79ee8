"""Logging for the package: ``get_logger(__name__)`` instead of ``print``.

Inside a Hydra job, Hydra configures the root logger (``hydra/job_logging: default``: a console
handler on stdout and a file handler on ``<run dir>/<job name>.log``), and every ``settling.*``
logger propagates to it, so ``evaluate.log``, ``proposal.log`` and ``critic.log`` hold what the run
reported. Outside Hydra (``eval/main.py``, a notebook, a test) the root logger usually has no
handler; then a fallback handler on the ``settling`` logger prints INFO and above to stderr, so
nothing is lost. As soon as the root logger has a handler, the fallback stays silent, so a message
is never written twice.

    from settling.logs import get_logger
    log = get_logger(__name__)
    log.info("batched harness: Table 2 + 1,200-run sweep ...")
"""
from __future__ import annotations

import logging
import sys

ROOT = "settling"


class _FallbackHandler(logging.Handler):
    """Writes a record only while nobody configured the root logger (no Hydra, no basicConfig)."""

    def emit(self, record: logging.LogRecord) -> None:
        if logging.getLogger().handlers:
            return
        try:
            sys.stderr.write(self.format(record) + "\n")
            sys.stderr.flush()
        except Exception:                       # never let logging break a run
            self.handleError(record)


def _package_logger() -> logging.Logger:
    logger = logging.getLogger(ROOT)
    if not any(isinstance(h, _FallbackHandler) for h in logger.handlers):
        handler = _FallbackHandler(logging.INFO)
        handler.setFormatter(logging.Formatter("%(message)s"))
        logger.addHandler(handler)
        if logger.level == logging.NOTSET:
            logger.setLevel(logging.INFO)       # INFO passes even when the root sits at WARNING
    return logger


def get_logger(name: str = ROOT) -> logging.Logger:
    """The ``logging`` logger for ``name``, placed under ``settling`` (``"__main__"`` becomes
    ``"settling.__main__"``) so that the fallback handler above covers it."""
    _package_logger()
    if name != ROOT and not name.startswith(ROOT + "."):
        name = f"{ROOT}.{name}"
    return logging.getLogger(name)
