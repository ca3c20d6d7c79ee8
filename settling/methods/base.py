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
from typing import List, Optional

import torch

from settling.errors import require


@dataclass
class ComputeSweep:
    """The compute each method is swept over (the validity-against-compute curves): a method says which of
    these knobs it has (``Method.compute_curve``)."""

    sample_steps: List[int] = field(default_factory=lambda: [1, 2, 5, 10, 25, 50, 100, 200])  # a sampler's steps
    starts: List[int] = field(default_factory=lambda: [1, 2, 4, 8])            # multi-start and best-of-N starts
    settle_fractions: List[float] = field(default_factory=lambda: [0.125, 0.25, 0.5, 1.0])   # x the operator's steps
    # (starts, steps) of multi-start Settling at small budgets, to compare at <= 1/5 of DDPM's evaluations
    small: List[List[int]] = field(default_factory=lambda: [[1, 4], [1, 8], [2, 4]])   # multi-start (starts, steps) pairs at small budgets

    def __post_init__(self):
        for key in ("sample_steps", "starts"):
            v = getattr(self, key)
            require(all(isinstance(n, int) and n >= 1 for n in v), key, "a list of integers >= 1", list(v))
        require(all(0 < f <= 1 for f in self.settle_fractions), "settle_fractions", "values in (0, 1]",
                list(self.settle_fractions))
        require(all(len(p) == 2 and min(p) >= 1 for p in self.small), "small", "a list of [starts, steps] >= 1",
                [list(p) for p in self.small])


@dataclass
class MethodOutput:
    paths: torch.Tensor                      # the decoded states: (B, N, 2) waypoints on the path tasks
    diverged: torch.Tensor                   # (B,) bool: a NaN or inf anywhere in the run
    net_evals: float = 0.0                   # network evaluations per context
    grad_evals: float = 0.0                  # energy-gradient evaluations per context
    info: dict = field(default_factory=dict)  # method-specific extras: 'state', 'stats', 'energy', ...


class Method:
    """Base class. Subclasses set ``tasks`` (the task names they make sense for; ``None``: any task
    that has what they need) and implement ``__call__``."""

    tasks: Optional[tuple] = None
    stochastic: bool = False                 # do repeated draws with other generators differ?
    stream: Optional[str] = None             # whose random stream it draws from (its spec's ``stream``: another
                                             # method's name, for the same draws); None: its own name

    def __call__(self, contexts, generator: Optional[torch.Generator] = None) -> MethodOutput:
        raise NotImplementedError

    def variant(self, **knobs) -> "Method":
        """The same method with some knobs changed (the compute and sensitivity sweeps)."""
        raise TypeError(f"{type(self).__name__} has no knobs to vary; got {sorted(knobs)}")

    def compute_curve(self, sweep: ComputeSweep) -> list:
        """[(point, method)]: this method at each compute of ``sweep`` it has a knob for (none: [])."""
        return []


def nonfinite_rows(x: torch.Tensor) -> torch.Tensor:
    """(B,) bool: the rows of ``x`` that hold a NaN or inf (a diverged run)."""
    return ~torch.isfinite(x.flatten(1)).all(1)
