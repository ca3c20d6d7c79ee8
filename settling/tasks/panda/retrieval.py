"""The nearest training demonstrations as a sampler: a problem's starts are the demonstrations of the training
problems nearest to it (``NearestDemonstrations``, the task's fixed component ``nearest``).

A state is a path's deviation from its own straight joint-space line, so a demonstration's state laid on another
problem's line is a path between that problem's start and goal with the demonstration's bends. The neighbours
are the demonstrations of the training problems trained on (never a validation or test problem) in the problem's
family, nearest by the distance between the (start, goal) pairs (14 joint angles). No network is evaluated.
"""
from __future__ import annotations

from typing import Callable, Optional

import torch

from settling.errors import ConfigError


def deviations(paths: torch.Tensor) -> torch.Tensor:
    """(M, W, 7): each path (M, W, 7) minus its own straight line from its start to its goal."""
    t = torch.linspace(0, 1, paths.shape[1], dtype=paths.dtype, device=paths.device)[None, :, None]
    return paths - (paths[:, :1] + t * (paths[:, -1:] - paths[:, :1]))


def nearest(query_ends, query_family, ends, family, k: int) -> torch.Tensor:
    """(B, k): the indices of the k rows of ``ends`` (M, 14) in the query's family nearest to each query (B, 14),
    nearest first (ties: the lower index). ConfigError where a family has fewer than k rows."""
    d = torch.cdist(query_ends, ends)
    d[query_family[:, None] != family[None, :]] = float("inf")
    dist, idx = torch.sort(d, dim=1, stable=True)
    if k > ends.shape[0] or not torch.isfinite(dist[:, k - 1]).all():
        raise ConfigError(f"nearest demonstrations: a problem's family has fewer than {k} demonstrations to draw")
    return idx[:, :k]


class NearestDemonstrations:
    """``sample(context, generator, index)``: per row of ``context``, the demonstration ``index`` (0: the nearest)
    of its problem's neighbours, as a state; (states (B, D), 0 network evaluations). ``bank()`` returns the
    demonstrations (paths (M, W, 7), family (M,)); it is called once, at the first draw."""

    def __init__(self, bank: Callable[[], tuple]):
        self._bank_fn, self._bank = bank, None

    def sample(self, context, generator: Optional[torch.Generator] = None, index: Optional[torch.Tensor] = None):
        if self._bank is None:
            paths, family = self._bank_fn()
            self._bank = (paths, torch.cat([paths[:, 0], paths[:, -1]], 1), family)
        paths, ends, family = self._bank
        index = torch.zeros(len(context), dtype=torch.int64) if index is None else index.to(torch.int64).cpu()
        near = nearest(torch.cat([context.start, context.goal], 1).to(ends), context.family.cpu(), ends, family,
                       int(index.max()) + 1)
        pick = near[torch.arange(len(context)), index]
        dev = deviations(paths[pick])[:, 1:-1].flatten(1)
        return dev.to(device=context.start.device, dtype=context.start.dtype), 0
