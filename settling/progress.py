"""Progress bars that do not flood a redirected log.

On a terminal, ``progress`` is an ordinary ``tqdm`` bar. When its stream is not a terminal (a job's
output redirected to a file, a CI log), tqdm would still redraw the bar with a carriage return ten
times a second, which leaves thousands of ``\\r``-joined updates in the file. There, ``progress``
prints one plain ASCII line per update instead, at most one every ``interval`` seconds (30 by
default), plus the first and the last: a two-minute training run leaves about six lines.

    from settling.progress import progress
    for batch in progress(batches, desc="throughput"):
        ...
    bar = progress(total=steps, desc="train critic"); bar.update(); bar.close()

``SETTLING_PROGRESS=off`` disables every bar; ``SETTLING_PROGRESS=tty`` forces terminal bars.
"""
from __future__ import annotations

import os
import sys
from typing import Iterable, Optional

from tqdm import tqdm

NON_TTY_INTERVAL = 30.0      # seconds between two progress lines in a redirected log


class _LineWriter:
    """A file wrapper for tqdm: each redraw (``\\r`` + status) becomes one line ending in ``\\n``;
    blank redraws (tqdm clearing a bar) are dropped."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, s: str) -> None:
        text = s.replace("\r", "").replace("\x1b[A", "").strip()
        if text:
            self.stream.write(text + "\n")

    def flush(self) -> None:
        flush = getattr(self.stream, "flush", None)
        if flush is not None:
            flush()


class _SparseBar(tqdm):
    """tqdm whose postfix and description changes wait for the next timed line instead of printing one."""

    def set_postfix(self, ordered_dict=None, refresh=True, **kwargs):
        super().set_postfix(ordered_dict, refresh=False, **kwargs)

    def set_postfix_str(self, s="", refresh=True):
        super().set_postfix_str(s, refresh=False)

    def set_description(self, desc=None, refresh=True):
        super().set_description(desc, refresh=False)

    def set_description_str(self, desc=None, refresh=True):
        super().set_description_str(desc, refresh=False)


def _is_tty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):     # no isatty, or a closed stream
        return False


def progress(iterable: Optional[Iterable] = None, *, total: Optional[int] = None, desc: Optional[str] = None,
             disable: bool = False, interval: float = NON_TTY_INTERVAL, **kw) -> tqdm:
    """A ``tqdm`` bar over ``iterable`` (or a manual one of ``total`` steps) that stays sparse off a TTY.

    ``file`` (default ``sys.stderr``) and any other tqdm keyword pass through. Off a terminal,
    ``interval`` is the least number of seconds between two printed lines; ``leave`` is forced on so
    that the last line (the totals) is kept.
    """
    mode = os.environ.get("SETTLING_PROGRESS", "").strip().lower()
    stream = kw.pop("file", None) or sys.stderr
    if mode in ("off", "0", "false", "no"):
        disable = True
    if disable or mode == "tty" or _is_tty(stream):
        return tqdm(iterable, total=total, desc=desc, disable=disable, file=stream, **kw)
    kw.update(leave=True, ascii=True, dynamic_ncols=False, mininterval=interval, maxinterval=max(interval, 1.0),
              miniters=0)
    kw.setdefault("ncols", 100)
    return _SparseBar(iterable, total=total, desc=desc, file=_LineWriter(stream), **kw)
