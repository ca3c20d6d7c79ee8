"""A Task knows its contexts, its state space, its validity rule and metrics, and its analytic parts.

    contexts = task.contexts(seeds)                 # a BatchedContext, seed i -> default_rng(i)
    per_ctx  = task.score(output, contexts)         # {metric: (B,)}, always 'valid' and 'diverged'
    row      = task.summarise(per_ctx, contexts)    # the table row
    energy   = task.analytic_energy(op)             # E_constraint, or None where the task has none
    mean     = task.mean_proposal()                 # the analytic conditional mean, or None

A method never learns which task it runs on; the harness pairs the two and scores every method
by the task's one rule. For learning, ``task.demonstrations(...)`` gives valid states per context.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch


@dataclass
class Demonstrations:
    """Valid states of a set of training contexts, flat over the demonstrations."""

    contexts: object                 # a BatchedContext of C contexts
    states: torch.Tensor             # (M, D)
    context: torch.Tensor            # (M,) int64 index into ``contexts``
    length: Optional[torch.Tensor] = None    # (M,) path length, where the task defines it
    code: Optional[torch.Tensor] = None      # (M,) mode / homotopy class, where the task defines it

    def __len__(self) -> int:
        return self.states.shape[0]

    @property
    def features(self) -> torch.Tensor:
        """(C, F) float32 context features, what every learned model reads."""
        return self.contexts.features().float()


class Task:
    """Base class: subclasses set ``name`` and ``space`` and implement what they support."""

    name: str = "task"

    def contexts(self, seeds, **kw):
        raise NotImplementedError

    def score(self, output, contexts) -> dict:
        raise NotImplementedError

    def summarise(self, per_context: dict, contexts) -> dict:
        raise NotImplementedError

    def analytic_energy(self, op=None):
        return None

    def mean_proposal(self):
        return None
