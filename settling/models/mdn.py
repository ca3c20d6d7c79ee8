"""A mixture density network: a mode-preserving proposal and sampler (a baseline of the learned test).

It works on the state's free coordinates, standardised by the training demonstrations; ``best``
returns the mean of the most probable component, ``sample`` one draw of the mixture, each with the
network evaluations per context (1), so the report can count compute.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from settling.errors import require
from settling.models.base import FreeStateModel, check_sizes, mlp


class MDN(FreeStateModel):
    """p(s | c) = sum_j pi_j N(mu_j, diag sigma_j^2), sigma_j = softplus(.) + sigma_min (a floor)."""

    def __init__(self, space: dict, features: dict, components: int = 4, hidden: int = 64, depth: int = 2,
                 activation: str = "silu", sigma_min: float = 1e-2, encoder: str = "flat", encoder_width: int = 64):
        super().__init__(space, features, encoder, encoder_width)
        check_sizes(components=components, hidden=hidden, depth=depth)
        require(sigma_min > 0, "sigma_min", "> 0", sigma_min)
        self.components, self.sigma_min = int(components), float(sigma_min)
        self.net = mlp(self.encoder.out_dim, components * (1 + 2 * self.n_free), hidden, depth, activation)

    def params(self, h):
        """The mixture of an encoded context h (B, encoder.out_dim)."""
        out = self.net(h)
        J, F = self.components, self.n_free
        log_pi = torch.log_softmax(out[:, :J], dim=1)                                  # (B, J)
        mu = out[:, J:J + J * F].reshape(-1, J, F)
        sigma = nn.functional.softplus(out[:, J + J * F:].reshape(-1, J, F)) + self.sigma_min
        return log_pi, mu, sigma

    def nll(self, feats, z) -> torch.Tensor:
        """(B,) -log p(z | c) in standardised coordinates, via logsumexp (finite for any finite input)."""
        log_pi, mu, sigma = self.params(self.encode(feats))
        diff = (z[:, None, :] - mu) / sigma
        log_n = -0.5 * diff.pow(2).sum(-1) - sigma.log().sum(-1) - 0.5 * self.n_free * math.log(2 * math.pi)
        return -torch.logsumexp(log_pi + log_n, dim=1)

    @torch.no_grad()
    def best(self, context):
        """The mean of the most probable component."""
        log_pi, mu, _ = self.params(self.feats(context))
        return self.full_state(mu[torch.arange(mu.shape[0]), log_pi.argmax(1)]), 1

    @torch.no_grad()
    def sample(self, context, generator: torch.Generator, temperature: float = 1.0):
        """A component by its weight, then its Gaussian with the scale times ``temperature`` (0: its mean)."""
        log_pi, mu, sigma = self.params(self.feats(context))
        j = torch.multinomial(log_pi.exp(), 1, generator=generator).squeeze(1)
        b = torch.arange(mu.shape[0])
        z = mu[b, j] + temperature * sigma[b, j] * torch.randn(mu[b, j].shape, generator=generator)
        return self.full_state(z), 1

    def forward(self, context):   # the proposal interface of Settling: the best component
        return self.best(context)[0]

    def loss(self, batch, generator):
        return self.nll(batch.features, self.to_z(batch.states)).mean(), {}

    def score(self, heldout) -> dict:
        with torch.no_grad():
            b = heldout.everything()
            return {"nll": float(self.nll(b.features, self.to_z(b.states)).mean())}
