"""Implicit behaviour cloning (Florence et al.): an energy E_theta(z, c) trained with InfoNCE, sampled by
Langevin descent or derivative-free resampling (a baseline of the learned test).

The negatives of each positive are uniform in the training box, a ``langevin_fraction`` of them
refined by Langevin on the current energy, and a ``near_fraction`` the positive plus small noise.
"""
from __future__ import annotations

import math

import torch

from settling.errors import ConfigError, require
from settling.models.base import FreeStateModel, check_sizes, mlp


class IBCEnergy(FreeStateModel):
    """E_theta(z, c) trained with InfoNCE against uniform and Langevin-refined negatives (IBC).

    Inference draws ``samples`` uniform candidates in the training box and either runs noisy
    Langevin descent on them (``langevin``) or IBC's derivative-free iterative resampling
    (``dfo``), then returns the lowest-energy candidate.
    """

    def __init__(self, space: dict, features: dict, hidden: int = 128, depth: int = 3, activation: str = "silu",
                 box_pad: float = 0.1, encoder: str = "flat", encoder_width: int = 64, negatives: int = 32,
                 langevin_fraction: float = 0.5, langevin_steps: int = 3, langevin_step_size: float = 0.01,
                 langevin_noise: float = 0.1, near_fraction: float = 0.0, near_sigma: float = 0.1):
        super().__init__(space, features, encoder, encoder_width)
        check_sizes(hidden=hidden, depth=depth, negatives=negatives)
        for key, v in (("langevin_fraction", langevin_fraction), ("near_fraction", near_fraction)):
            require(0 <= v <= 1, key, "in [0, 1]", v)
        require(box_pad >= 0, "box_pad", ">= 0", box_pad)
        self.nce = dict(negatives=negatives, langevin_fraction=langevin_fraction, langevin_steps=langevin_steps,
                        langevin_step_size=langevin_step_size, langevin_noise=langevin_noise,
                        near_fraction=near_fraction, near_sigma=near_sigma)
        self.box_pad = float(box_pad)
        self.register_buffer("lo", -3 * torch.ones(self.n_free))
        self.register_buffer("hi", 3 * torch.ones(self.n_free))
        self.net = mlp(self.n_free + self.encoder.out_dim, 1, hidden, depth, activation)

    def loss(self, batch, generator):
        nce, _ = info_nce(self, batch.features, self.to_z(batch.states), generator, **self.nce)
        return nce, {}

    def score(self, heldout) -> dict:
        b = heldout.everything()
        nce, logits = info_nce(self, b.features, self.to_z(b.states), torch.Generator().manual_seed(0), **self.nce)
        return {"info_nce": float(nce.detach()), "top1": float((logits.argmax(1) == 0).float().mean())}

    def set_normaliser(self, states):
        super().set_normaliser(states)
        z = self.to_z(states)
        span = z.amax(0) - z.amin(0)
        self.lo.copy_(z.amin(0) - self.box_pad * span)
        self.hi.copy_(z.amax(0) + self.box_pad * span)

    def energy(self, z, feats):                 # z (B, S, F), encoded context feats (B, Fc) -> (B, S)
        B, S, _ = z.shape
        f = feats[:, None, :].expand(B, S, feats.shape[1])
        return self.net(torch.cat((z, f), dim=-1)).squeeze(-1)

    def uniform(self, shape, generator):
        return self.lo + (self.hi - self.lo) * torch.rand(*shape, self.n_free, generator=generator)

    def langevin(self, z, feats, *, steps, step_size, noise, generator):
        """Noisy gradient descent on E with a step size decaying linearly to 10%; z stays in the box."""
        for i in range(steps):
            lr = step_size * (1.0 - 0.9 * i / max(1, steps - 1))
            with torch.enable_grad():
                zz = z.detach().requires_grad_(True)
                (g,) = torch.autograd.grad(self.energy(zz, feats).sum(), zz)
            z = z - lr * g.clamp(-1.0 / lr, 1.0 / lr) + noise * math.sqrt(2 * lr) * torch.randn(z.shape, generator=generator)
            z = torch.maximum(torch.minimum(z, self.hi), self.lo)
        return z.detach()

    @torch.no_grad()
    def sample(self, context, generator, *, method="langevin", samples=64, steps=50, step_size=0.01, noise=0.1,
               dfo_iters=3, dfo_sigma=0.33, dfo_shrink=0.5):
        feats = self.feats(context)
        B = feats.shape[0]
        z = self.uniform((B, samples), generator)
        if method == "langevin":
            z = self.langevin(z, feats, steps=steps, step_size=step_size, noise=noise, generator=generator)
            evals = samples * (steps + 1)
        elif method == "dfo":
            sigma = dfo_sigma
            for _ in range(dfo_iters):
                p = torch.softmax(-self.energy(z, feats), dim=1)
                idx = torch.multinomial(p, samples, replacement=True, generator=generator)
                z = torch.gather(z, 1, idx[..., None].expand_as(z))
                z = z + sigma * torch.randn(z.shape, generator=generator)
                z = torch.maximum(torch.minimum(z, self.hi), self.lo)
                sigma *= dfo_shrink
            evals = samples * (dfo_iters + 1)
        else:
            raise ConfigError(f"inference must be 'langevin' or 'dfo', got {method!r}")
        best = self.energy(z, feats).argmin(1)
        return self.full_state(z[torch.arange(B), best]), evals


def info_nce(model, feats, zp, gen, *, negatives: int, langevin_fraction: float, langevin_steps: int,
             langevin_step_size: float, langevin_noise: float, near_fraction: float = 0.0, near_sigma: float = 0.1):
    """IBC's InfoNCE: the positive ``zp`` (B, F) against ``negatives`` draws per positive: uniform in
    the training box, a ``langevin_fraction`` of them refined by Langevin on the current energy, and
    a ``near_fraction`` replaced by the positive plus N(0, near_sigma^2) noise (standardised units),
    so the energy must also be sharp near the data, where uniform negatives never land.
    ``feats`` are the raw context features; the model encodes them. Returns (loss, logits)."""
    B = zp.shape[0]
    h = model.encode(feats)
    neg = model.uniform((B, negatives), gen)
    n_ref = int(round(langevin_fraction * negatives))
    n_near = min(negatives - n_ref, int(round(near_fraction * negatives)))
    if n_ref:
        model.eval()
        neg[:, :n_ref] = model.langevin(neg[:, :n_ref], h.detach(), steps=langevin_steps,
                                        step_size=langevin_step_size, noise=langevin_noise, generator=gen)
        model.train()
    if n_near:
        neg[:, negatives - n_near:] = zp[:, None] + near_sigma * torch.randn(B, n_near, zp.shape[1], generator=gen)
    cand = torch.cat((zp[:, None], neg), dim=1)                                    # (B, 1 + negatives, F), positive first
    logits = -model.energy(cand, h)
    return torch.nn.functional.cross_entropy(logits, torch.zeros(B, dtype=torch.long)), logits
