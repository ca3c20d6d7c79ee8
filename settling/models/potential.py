"""Potential-based diffusion (after Luo et al., ICML 2024): a DDPM whose noise prediction is the gradient of
an energy that is a sum of one potential per obstacle, so that it composes to any number of obstacles.

    eps(z_t, t, c) = grad_z [ U_0(z_t, t) + sum_k U(z_t, t, o_k) ]

U_0 is the obstacle-free prior, U one MLP shared by every obstacle, of the standardised free state, the
obstacle's token (x, 4y, 8r) and the time. Trained with the DDPM noise loss on the scene's sum (Luo et al.
train potentials on scenes and add them at test time; here the sum is trained over K = train_ks, and
added over any K at test time). Sampling is the DDPM's, one energy gradient per denoising step.
"""
from __future__ import annotations

import torch

from settling.errors import require
from settling.models.base import check_sizes, features_of, mlp, time_embedding
from settling.models.ddpm import DDPM


class PotentialDiffusion(DDPM):
    """A DDPM with eps = grad of a per-obstacle sum of potentials (reads obstacle tokens [x, y, r, mask])."""

    def __init__(self, space: dict, features: dict, diffusion_steps: int = 200, hidden: int = 128, depth: int = 3,
                 activation: str = "silu", prior_hidden: int = 128):
        require(features.get("token_dim") == 4, "features.token_dim",
                "4 (circular obstacles [x, y, r, mask]) for potential-based diffusion", features.get("token_dim"))
        check_sizes(prior_hidden=prior_hidden)
        super().__init__(space, features, diffusion_steps=diffusion_steps, hidden=hidden, depth=depth,
                         activation=activation, encoder="flat")
        self.net = mlp(self.n_free + 3 + 16, 1, hidden, depth, activation)          # U(z, o_k, t)
        self.prior = mlp(self.n_free + 16, 1, prior_hidden, depth, activation)       # U_0(z, t)

    def encode(self, feats: torch.Tensor) -> torch.Tensor:
        """The obstacle tokens themselves, (B, 4K) flat: the potentials read each one."""
        return feats.to(next(self.net.parameters()).dtype)

    def feats(self, context) -> torch.Tensor:
        return self.encode(features_of(context))

    def energy(self, z: torch.Tensor, t: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        """(B,) U_0 + sum over the real obstacles of U."""
        B = z.shape[0]
        o = tokens.reshape(B, -1, 4)
        K = o.shape[1]
        emb = time_embedding(t)
        tok = torch.stack((o[..., 0], 4 * o[..., 1], 8 * o[..., 2]), -1)                  # (B, K, 3)
        x = torch.cat((z[:, None].expand(B, K, -1), tok, emb[:, None].expand(B, K, -1)), -1)
        per = self.net(x).squeeze(-1) * (o[..., 3] > 0).to(z.dtype)
        return self.prior(torch.cat((z, emb), 1)).squeeze(-1) + per.sum(1)

    def eps(self, z, t, h):
        with torch.enable_grad():
            zz = z if z.requires_grad else z.detach().requires_grad_(True)
            e = self.energy(zz, t, h).sum()
            return torch.autograd.grad(e, zz, create_graph=self.training)[0]
