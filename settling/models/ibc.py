"""Implicit behaviour cloning (Florence et al.): an energy E_theta(z, c) trained with InfoNCE, sampled by
Langevin descent or derivative-free resampling (a baseline of the learned test).

The negatives of each positive are uniform in the training box, a ``langevin_fraction`` of them
refined by Langevin on the current energy, and a ``near_fraction`` the positive plus small noise.

``langevin='ibc'`` is the released IBC's Langevin (google-research/ibc, ``mcmc.py`` defaults and the
particle configs): each step moves by step_t (0.5 dE/dz + N(0, 1)), clipped to +-0.1 x half the box's
width per coordinate, with step_t on a polynomial schedule from 1e-1 to 1e-5 (power 2) over the chain;
``grad_margin`` adds IBC's gradient penalty, mean(max(0, |dE/dz|_inf - margin)^2) at the counter-examples.
``langevin='linear'`` is this project's earlier form (a step decaying linearly to 10%, noise sqrt(2 lr)).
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
                 langevin_noise: float = 0.1, near_fraction: float = 0.0, near_sigma: float = 0.1,
                 langevin: str = "linear", grad_margin: float | None = None):
        super().__init__(space, features, encoder, encoder_width)
        check_sizes(hidden=hidden, depth=depth, negatives=negatives)
        require(langevin in ("linear", "ibc"), "langevin", "'linear' or 'ibc'", langevin)
        require(grad_margin is None or grad_margin >= 0, "grad_margin", "null or >= 0", grad_margin)
        self.recipe, self.grad_margin = langevin, grad_margin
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
        nce, logits, neg, h = info_nce(self, batch.features, self.to_z(batch.states), generator, **self.nce,
                                       return_negatives=True)
        if self.grad_margin is None:
            return nce, {}
        with torch.enable_grad():
            zz = neg.detach().requires_grad_(True)
            (g,) = torch.autograd.grad(self.energy(zz, h).sum(), zz, create_graph=True)
        penalty = (g.abs().amax(-1) - self.grad_margin).clamp(min=0).pow(2).mean()
        return nce + penalty, {"grad_penalty": float(penalty.detach())}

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
        """Noisy gradient descent on E (the model's ``langevin`` recipe); z stays in the box."""
        if self.recipe == "ibc":
            return self._langevin_ibc(z, feats, steps=steps, noise=noise, generator=generator)
        for i in range(steps):
            lr = step_size * (1.0 - 0.9 * i / max(1, steps - 1))
            with torch.enable_grad():
                zz = z.detach().requires_grad_(True)
                (g,) = torch.autograd.grad(self.energy(zz, feats).sum(), zz)
            z = z - lr * g.clamp(-1.0 / lr, 1.0 / lr) + noise * math.sqrt(2 * lr) * torch.randn(z.shape, generator=generator)
            z = torch.maximum(torch.minimum(z, self.hi), self.lo)
        return z.detach()

    def _langevin_ibc(self, z, feats, *, steps, noise, generator, init=1e-1, final=1e-5, power=2.0, clip=0.1):
        """IBC's Langevin: z -= clip(step_t (0.5 dE/dz + noise N(0, 1)), +-clip x half the box), step_t polynomial."""
        limit = clip * 0.5 * (self.hi - self.lo)
        for i in range(steps):
            step = (init - final) * (1 - i / max(1, steps - 1)) ** power + final
            with torch.enable_grad():
                zz = z.detach().requires_grad_(True)
                (g,) = torch.autograd.grad(self.energy(zz, feats).sum(), zz)
            delta = step * (0.5 * g + noise * torch.randn(z.shape, generator=generator))
            z = z - torch.maximum(torch.minimum(delta, limit), -limit)
            z = torch.maximum(torch.minimum(z, self.hi), self.lo)
        return z.detach()

    @torch.no_grad()
    def sample(self, context, generator, *, method="langevin", samples=64, steps=50, step_size=0.01, noise=0.1,
               dfo_iters=3, dfo_sigma=0.33, dfo_shrink=0.5):
        """The lowest-energy of ``samples`` candidates per context after Langevin or DFO; contexts are taken
        in chunks of at most 2^20 / samples (IBC's DFO draws 16,384 candidates each), one stream throughout."""
        if method not in ("langevin", "dfo"):
            raise ConfigError(f"inference must be 'langevin' or 'dfo', got {method!r}")
        feats = self.feats(context)
        chunk = max(1, (1 << 20) // samples)
        kw = dict(method=method, samples=samples, steps=steps, step_size=step_size, noise=noise, dfo_iters=dfo_iters,
                  dfo_sigma=dfo_sigma, dfo_shrink=dfo_shrink)
        z = torch.cat([self._best(feats[i:i + chunk], generator, **kw) for i in range(0, feats.shape[0], chunk)])
        evals = samples * ((steps if method == "langevin" else dfo_iters) + 1)
        return self.full_state(z), evals

    def _best(self, feats, generator, *, method, samples, steps, step_size, noise, dfo_iters, dfo_sigma, dfo_shrink):
        B = feats.shape[0]
        z = self.uniform((B, samples), generator)
        if method == "langevin":
            z = self.langevin(z, feats, steps=steps, step_size=step_size, noise=noise, generator=generator)
        else:
            sigma = dfo_sigma
            for _ in range(dfo_iters):
                p = torch.softmax(-self.energy(z, feats), dim=1)
                idx = torch.multinomial(p, samples, replacement=True, generator=generator)
                z = torch.gather(z, 1, idx[..., None].expand_as(z))
                z = z + sigma * torch.randn(z.shape, generator=generator)
                z = torch.maximum(torch.minimum(z, self.hi), self.lo)
                sigma *= dfo_shrink
        return z[torch.arange(B), self.energy(z, feats).argmin(1)]


def info_nce(model, feats, zp, gen, *, negatives: int, langevin_fraction: float, langevin_steps: int,
             langevin_step_size: float, langevin_noise: float, near_fraction: float = 0.0, near_sigma: float = 0.1,
             return_negatives: bool = False):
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
    loss = torch.nn.functional.cross_entropy(logits, torch.zeros(B, dtype=torch.long))
    return (loss, logits, neg, h) if return_negatives else (loss, logits)
