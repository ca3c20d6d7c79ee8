"""Up-front checks of what a run will need, so a too-large request fails in one line, not after
minutes of swapping: ``require_memory(key, n_bytes)`` compares an estimate with the memory free."""
from __future__ import annotations

import os

from settling.errors import ConfigError

SHARE = 0.8      # refuse an estimate above this share of the memory available now


def available_bytes() -> int:
    """MemAvailable from /proc/meminfo where there is one, else the physical memory."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def _gib(n: float) -> str:
    return f"{n / 2 ** 30:.3g} GiB"


def require_memory(key: str, value, n_bytes: float) -> None:
    """Raise ConfigError naming ``key`` when ``n_bytes`` exceeds SHARE of the available memory."""
    free = available_bytes()
    if n_bytes > SHARE * free:
        raise ConfigError(f"{key}={value} needs about {_gib(n_bytes)} of memory, but {_gib(free)} is available; "
                          f"lower {key} (or run in parts)")
