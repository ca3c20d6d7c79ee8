"""Proposals: context -> initial state (B, D). Mean-seeking by design (the paper's Module I)."""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from settling.envs.geometric import conditional_mean_path
from settling.states import StateSpace


class ConditionalMean(nn.Module):
    """The analytic proposal: the arithmetic mean of the two designated modes, in state space.

    In every protocol context the mean path is y = 0, so the spline heights are all zero.
    """

    def __init__(self, space: StateSpace):
        super().__init__()
        self.space = space

    def forward(self, context) -> torch.Tensor:
        mean = torch.as_tensor(conditional_mean_path(self.space.n_waypoints), dtype=context.centres.dtype,
                               device=context.centres.device)                       # (N, 2)
        state = self.space.encode(mean[None])                                       # (1, D)
        return state.expand(len(context), -1).clone()


def seeded_tie_break(seeds, sigma: float, interior: torch.Tensor, *, offset: int = 30000,
                     dtype=torch.float64, device=None) -> torch.Tensor:
    """The released one-time tie-break: for context seed i, the interior coordinates get
    ``default_rng(i + offset).normal(0, sigma, n_interior)``; pinned coordinates get 0."""
    if sigma < 0:
        raise ValueError(f"tie-break sigma must be >= 0, got {sigma}")
    interior = interior.cpu().numpy().astype(bool)
    eps = np.zeros((len(seeds), interior.size))
    for b, seed in enumerate(seeds):
        eps[b, interior] = np.random.default_rng(int(seed) + offset).normal(0.0, sigma, int(interior.sum()))
    return torch.as_tensor(eps, dtype=dtype, device=device)
