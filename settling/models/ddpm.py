"""A conditional DDPM over the state's free coordinates (a mode-preserving baseline of the learned test).

Nichol and Dhariwal's cosine schedule; ancestral sampling over all diffusion steps or, respaced, over
fewer of them (the same model, fewer network evaluations). ``sample`` returns the states and the
network evaluations per context.
"""
from __future__ import annotations

import math

import torch

from settling.errors import ConfigError
from settling.models.base import FreeStateModel, check_sizes, mlp, time_embedding


def cosine_alpha_bar(T: int) -> torch.Tensor:
    """Nichol & Dhariwal's cosine schedule: alpha_bar(t) for t = 0..T (alpha_bar(0) = 1)."""
    s = 0.008
    t = torch.arange(T + 1, dtype=torch.float64) / T
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    return (f / f[0]).clamp(min=1e-5)


class DDPM(FreeStateModel):
    """eps_theta(z_t, t, c) with a cosine schedule over ``diffusion_steps`` steps; ancestral sampling."""

    def __init__(self, space: dict, features: dict, diffusion_steps: int = 50, hidden: int = 128, depth: int = 3,
                 activation: str = "silu", encoder: str = "flat", encoder_width: int = 64):
        super().__init__(space, features, encoder, encoder_width)
        check_sizes(diffusion_steps=diffusion_steps, hidden=hidden, depth=depth)
        self.T = self.max_steps = int(diffusion_steps)
        ab = cosine_alpha_bar(self.T)
        self.register_buffer("alpha_bar", ab.float(), persistent=False)
        self.register_buffer("beta", (1 - ab[1:] / ab[:-1]).clamp(max=0.999).float(), persistent=False)   # beta_1..T
        self.net = mlp(self.n_free + self.encoder.out_dim + 16, self.n_free, hidden, depth, activation)

    def eps(self, z, t, h):
        """The noise prediction at z_t for an encoded context h."""
        return self.net(torch.cat((z, h, time_embedding(t)), dim=1))

    def eps_loss(self, feats, z0, generator) -> torch.Tensor:
        """The epsilon-MSE at uniformly drawn diffusion steps (raw features, standardised states)."""
        feats = self.encode(feats)
        t = torch.randint(1, self.T + 1, (z0.shape[0],), generator=generator)
        noise = torch.randn(z0.shape, generator=generator)
        ab = self.alpha_bar[t][:, None]
        zt = ab.sqrt() * z0 + (1 - ab).sqrt() * noise
        return (self.eps(zt, t, feats) - noise).pow(2).sum(1).mean()

    def loss(self, batch, generator):
        return self.eps_loss(batch.features, self.to_z(batch.states), generator), {}

    def score(self, heldout) -> dict:
        with torch.no_grad():
            b = heldout.everything()
            return {"eps_mse": float(self.eps_loss(b.features, self.to_z(b.states), torch.Generator().manual_seed(0)))}

    def eps_error_by_t(self, heldout, buckets: int = 10) -> list[dict]:
        """The held-out epsilon-MSE in ``buckets`` equal ranges of t (where along the chain the model errs)."""
        b = heldout.everything()
        feats, z0 = self.encode(b.features), self.to_z(b.states)
        gen, out = torch.Generator().manual_seed(0), []
        edges = torch.linspace(1, self.T + 1, buckets + 1).long()
        with torch.no_grad():
            for lo, hi in zip(edges[:-1].tolist(), edges[1:].tolist()):
                t = torch.randint(lo, max(hi, lo + 1), (z0.shape[0],), generator=gen)
                noise = torch.randn(z0.shape, generator=gen)
                ab = self.alpha_bar[t][:, None]
                err = (self.eps(ab.sqrt() * z0 + (1 - ab).sqrt() * noise, t, feats) - noise).pow(2).sum(1).mean()
                out.append({"t_from": lo, "t_to": hi - 1, "eps_mse": float(err)})
        return out

    def timesteps(self, steps: int | None = None) -> list[int]:
        """The denoising timesteps, descending: all T, or ``steps`` of them spread evenly over 1..T
        (respacing, Nichol & Dhariwal 2021: the same model, fewer network evaluations)."""
        if steps is None or steps == self.T:
            return list(range(self.T, 0, -1))
        if not 1 <= steps <= self.T:
            raise ConfigError(f"denoise_steps must be in 1..{self.T} (the model's diffusion_steps), got {steps}")
        return sorted({int(round(float(x))) for x in torch.linspace(1, self.T, steps)}, reverse=True)

    @torch.no_grad()
    def sample(self, context, generator: torch.Generator, steps: int | None = None, guide=None,
               guide_scale: float = 0.0, guide_last: int = 0, trace: list | None = None):
        """Ancestral sampling over ``timesteps(steps)``; returns (states, network evaluations per context).

        ``guide(z) -> d cost / d z`` (standardised coordinates) guides the last ``guide_last`` denoising steps
        as Motion Planning Diffusion does: the posterior mean moves by -guide_scale * beta_t * guide(mean).
        ``trace`` (a list) receives (t, the state predicted for t = 0 from z_t, the state z_t) at every step."""
        h = self.feats(context)
        ts = self.timesteps(steps)
        z = torch.randn(h.shape[0], self.n_free, generator=generator)
        for i, t in enumerate(ts):
            t_prev = ts[i + 1] if i + 1 < len(ts) else 0
            ab, ab_prev = self.alpha_bar[t], self.alpha_bar[t_prev]
            # consecutive steps use the schedule's own beta_t (computed in float64), as the full sampler always did
            beta = self.beta[t - 1] if t_prev == t - 1 else (1 - ab / ab_prev).clamp(max=0.999)
            tt = torch.full((h.shape[0],), t, dtype=torch.long)
            eps = self.eps(z, tt, h)
            if trace is not None:
                trace.append((t, self.full_state((z - (1 - ab).sqrt() * eps) / ab.sqrt()), self.full_state(z)))
            mean = (z - beta / (1 - ab).sqrt() * eps) / (1 - beta).sqrt()
            if guide is not None and i >= len(ts) - guide_last:
                mean = mean - guide_scale * beta * guide(mean)
            if t_prev > 0:
                var = beta * (1 - ab_prev) / (1 - ab)                     # the posterior variance
                z = mean + var.sqrt() * torch.randn(z.shape, generator=generator)
            else:
                z = mean
        return self.full_state(z), len(ts)
