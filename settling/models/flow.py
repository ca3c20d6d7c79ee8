"""A conditional flow-matching policy (rectified flow) over the state's free coordinates: the few-step
generative baseline beside the DDPM.

Training (Lipman et al. 2023, "Flow Matching for Generative Modeling"; Liu et al. 2023, "Flow Straight and
Fast"): with x0 ~ N(0, I), x1 a standardised demonstration and t ~ U(0, 1), the straight path
x_t = (1 - t) x0 + t x1 has velocity x1 - x0, and v_theta(x_t, t, c) regresses it. Sampling integrates
dx/dt = v_theta from t = 0 to 1 with ``steps`` Euler steps, one network evaluation each.
"""
from __future__ import annotations

import torch

from settling.models.base import FreeStateModel, check_sizes, mlp, time_embedding

TIME_SCALE = 100.0      # t in [0, 1] -> the embedding's argument in [0, 100]


class FlowMatching(FreeStateModel):
    """v_theta(z_t, t, c): the velocity field of the straight path from noise to the demonstrations."""

    def __init__(self, space: dict, features: dict, hidden: int = 128, depth: int = 3, activation: str = "silu",
                 encoder: str = "flat", encoder_width: int = 64, sample_steps: int = 10):
        super().__init__(space, features, encoder, encoder_width)
        check_sizes(hidden=hidden, depth=depth, sample_steps=sample_steps)
        self.sample_steps = int(sample_steps)
        self.net = mlp(self.n_free + self.encoder.out_dim + 16, self.n_free, hidden, depth, activation)

    def velocity(self, z, t, h):
        """(B, F) the velocity at z (B, F), time t (B,), for an encoded context h."""
        return self.net(torch.cat((z, h, time_embedding(t * TIME_SCALE)), dim=1))

    def fm_loss(self, feats, x1, generator) -> torch.Tensor:
        h = self.encode(feats)
        x0 = torch.randn(x1.shape, generator=generator)                          # (B, F) noise
        t = torch.rand(x1.shape[0], generator=generator)                         # (B,)
        xt = (1 - t[:, None]) * x0 + t[:, None] * x1
        return (self.velocity(xt, t, h) - (x1 - x0)).pow(2).sum(1).mean()

    def loss(self, batch, generator):
        return self.fm_loss(batch.features, self.to_z(batch.states), generator), {}

    def score(self, heldout) -> dict:
        with torch.no_grad():
            b = heldout.everything()
            return {"fm_mse": float(self.fm_loss(b.features, self.to_z(b.states), torch.Generator().manual_seed(0)))}

    @torch.no_grad()
    def sample(self, context, generator: torch.Generator, steps: int | None = None):
        """Euler integration of the flow from N(0, I) at t = 0 to t = 1; returns (states, network evaluations)."""
        n = self.sample_steps if steps is None else int(steps)
        h = self.feats(context)
        z = torch.randn(h.shape[0], self.n_free, generator=generator)
        for i in range(n):
            z = z + self.velocity(z, torch.full((h.shape[0],), i / n), h) / n
        return self.full_state(z), n
