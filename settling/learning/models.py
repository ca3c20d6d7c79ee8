"""Learned components: an MLP proposal pi_phi(c) -> state and an MLP energy critic E_theta(s, c).

Both read the context through ``context.features()`` (the obstacles' vertical offsets), so they
plug into the same ``Settling`` method and ``settle`` operator as the analytic parts.
"""
from __future__ import annotations

import torch
from torch import nn

from settling.energies.analytic import Energy
from settling.states import make_state_space

ACTIVATIONS = {"silu": nn.SiLU, "softplus": nn.Softplus, "tanh": nn.Tanh, "gelu": nn.GELU}


def mlp(d_in: int, d_out: int, hidden: int, depth: int, activation: str) -> nn.Sequential:
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    layers, d = [], d_in
    for _ in range(depth):
        layers += [nn.Linear(d, hidden), ACTIVATIONS[activation]()]
        d = hidden
    layers.append(nn.Linear(d, d_out))
    return nn.Sequential(*layers)


class MLPProposal(nn.Module):
    """pi_phi(c): context features (B, F) -> state (B, D); pinned coordinates come from the state space."""

    kind = "proposal"

    def __init__(self, state: str = "spline", n_features: int = 2, hidden: int = 64, depth: int = 2,
                 activation: str = "silu", n_waypoints: int = 40, n_knots: int | None = None):
        super().__init__()
        self.hparams = dict(state=state, n_features=n_features, hidden=hidden, depth=depth, activation=activation,
                            n_waypoints=n_waypoints, n_knots=n_knots)
        self.space = make_state_space(state, n_waypoints, n_knots)
        pin = self.space.pin((-1.0, 0.0), (1.0, 0.0))
        self.register_buffer("free", ~pin.mask, persistent=False)
        self.register_buffer("pinned_values", pin.values, persistent=False)
        self.net = mlp(n_features, int(self.free.sum()), hidden, depth, activation)
        self.state_dim = self.space.dim

    def forward(self, context) -> torch.Tensor:
        feats = context.features() if hasattr(context, "features") else context
        out = self.pinned_values.to(feats.dtype).expand(feats.shape[0], -1).clone()   # (B, D)
        out[:, self.free] = self.net(feats.to(next(self.net.parameters()).dtype)).to(feats.dtype)
        return out


class MLPCritic(Energy):
    """E_theta(s, c): an MLP with smooth activations on [s, features(c)] -> (B,) energy.

    Its gradient comes from autograd (the ``Energy`` base class), so the operator needs nothing else.
    """

    kind = "critic"

    def __init__(self, state: str = "spline", n_features: int = 2, hidden: int = 128, depth: int = 3,
                 activation: str = "silu", n_waypoints: int = 40, n_knots: int | None = None):
        super().__init__()
        if activation in ("relu",):
            raise ValueError("the critic needs a smooth activation (silu, softplus, tanh, gelu)")
        self.hparams = dict(state=state, n_features=n_features, hidden=hidden, depth=depth, activation=activation,
                            n_waypoints=n_waypoints, n_knots=n_knots)
        self.state_dim = make_state_space(state, n_waypoints, n_knots).dim
        self.net = mlp(self.state_dim + n_features, 1, hidden, depth, activation)

    def forward(self, state, context) -> torch.Tensor:
        feats = context.features() if hasattr(context, "features") else context
        dtype = next(self.net.parameters()).dtype
        return self.net(torch.cat((state.to(dtype), feats.to(dtype)), dim=-1)).squeeze(-1).to(state.dtype)
