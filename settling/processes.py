"""Child processes that end with their parent, so that a ``kill -9`` of a run leaves no orphan working on.

``die_with_parent(parent)``, called first thing in a child (a pool worker's initializer, a forked planner):
on Linux it asks the kernel for SIGKILL when the parent dies (``prctl(PR_SET_PDEATHSIG)``), then checks that
the parent is still ``parent``, since it may have died before the request; elsewhere, or where ``prctl`` is
refused, a daemon thread polls ``os.getppid()`` and ends the child when it changes. The kernel's signal
follows the parent *thread* that started the child: start children from a thread that lives as long as they
should (the main thread, here).
"""
from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1
POLL_SECONDS = 0.5


def _end() -> None:
    if hasattr(signal, "SIGKILL"):
        os.kill(os.getpid(), signal.SIGKILL)
    os._exit(1)


def _poll(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(POLL_SECONDS)
    _end()


def _prctl() -> bool:
    """True if the kernel will SIGKILL this process when its parent dies."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL) == 0
    except (OSError, AttributeError):
        return False


def die_with_parent(parent: int) -> None:
    """End this process when ``parent`` (the pid that started it) dies, and at once if it already has."""
    if not _prctl():
        threading.Thread(target=_poll, args=(parent,), name="die-with-parent", daemon=True).start()
    if os.getppid() != parent:
        _end()
