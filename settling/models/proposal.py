"""The mean-seeking proposal pi_phi(c) -> state, trained with squared loss.

Under squared loss the best point estimate is the conditional mean (the paper's Theorem 1), so on
an ambiguous context this proposal lands between the valid modes: Settling starts from it.
"""
from __future__ import annotations

import torch

from settling.models.base import Proposal, check_sizes, features_of, make_encoder, mlp
from settling.states import make_state_space


def squared_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """mean over the batch of |pred - target|^2 (summed over coordinates)."""
    return (pred - target).pow(2).sum(1).mean()


class MLPProposal(Proposal):
    """pi_phi(c): context features (B, F) -> state (B, D); pinned coordinates come from the state space."""

    def __init__(self, space: dict, features: dict, hidden: int = 64, depth: int = 2, activation: str = "silu",
                 encoder: str = "flat", encoder_width: int = 64):
        super().__init__()
        check_sizes(hidden=hidden, depth=depth)
        self.space = make_state_space(**space)
        self.register_buffer("free", self.space.interior(), persistent=False)
        pinned = torch.zeros(self.space.dim, dtype=torch.float64) if self.space.pin is None else self.space.pin.values
        self.register_buffer("pinned_values", pinned, persistent=False)
        self.encoder = make_encoder(encoder, features, encoder_width)
        self.net = mlp(self.encoder.out_dim, int(self.free.sum()), hidden, depth, activation)
        self.state_dim = self.space.dim
        self.mean_target = None

    def forward(self, context) -> torch.Tensor:
        feats = features_of(context)
        out = self.pinned_values.to(feats.dtype).expand(feats.shape[0], -1).clone()   # (B, D)
        h = self.encoder(feats.to(next(self.net.parameters()).dtype))
        out[:, self.free] = self.net(h).to(feats.dtype)
        return out

    def prepare(self, train) -> None:
        self.mean_target = train.states.float().mean(0)                 # (D,) the mean demonstration

    def loss(self, batch, generator):
        return squared_loss(self(batch.features), batch.states.float()), {}

    def score(self, heldout) -> dict:
        """Held-out squared loss, and the mean distance to the mean training demonstration (on the paper's
        task, where both modes are the same in every context, that mean is the conditional mean)."""
        with torch.no_grad():
            b = heldout.everything()
            pred = self(b.features)
            out = {"mse": float(squared_loss(pred, b.states.float()))}
            if self.mean_target is not None:
                out["dist_to_mean_demonstration"] = float((pred - self.mean_target).norm(dim=1).mean())
        return out
