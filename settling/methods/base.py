"""A Method turns contexts into solutions and counts what that cost.

    output = method(contexts, generator)      # MethodOutput

``paths`` is what the task scores (for the path tasks, (B, N, 2) waypoints). ``generator`` is the
method's own seeded ``torch.Generator`` for every stochastic choice it makes; methods whose
streams are named by the context seeds (the paper's protocol) ignore it. ``net_evals`` and
``grad_evals`` are per context: a network forward pass counts as one net evaluation, a gradient
of an energy as one gradient evaluation (and, for a learned energy, one net evaluation too).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import torch


@dataclass
class MethodOutput:
    paths: torch.Tensor                      # (B, N, 2) for the path tasks; the task's solution type otherwise
    diverged: torch.Tensor                   # (B,) bool: a NaN or inf anywhere in the run
    net_evals: float = 0.0                   # network evaluations per context
    grad_evals: float = 0.0                  # energy-gradient evaluations per context
    info: dict = field(default_factory=dict)  # method-specific extras: 'state', 'stats', 'energy', ...


class Method:
    """Base class. Subclasses set ``tasks`` (the task names they make sense for; ``None``: any task
    that has what they need) and implement ``__call__``."""

    tasks: Optional[tuple] = None
    stochastic: bool = False                 # do repeated draws with other generators differ?

    def __call__(self, contexts, generator: Optional[torch.Generator] = None) -> MethodOutput:
        raise NotImplementedError


def no_divergence(paths: torch.Tensor) -> torch.Tensor:
    """(B,) bool: the rows of ``paths`` that hold a NaN or inf."""
    return ~torch.isfinite(paths.flatten(1)).all(1)
