"""Every learned model, task-free: they read a context only through ``context.features()``.

- ``MLPProposal`` pi_phi(c) -> state, trained with squared loss (the mean-seeking proposal);
- ``MLPCritic`` E_theta(s, c) -> (B,), trained with the margin loss: it plugs into ``Settling``
  as an energy;
- ``MDNProposal``, ``DDPM``, ``IBCEnergy``: mode-preserving baselines. They work on the state's
  free (unpinned) coordinates, standardised by the training demonstrations' mean and std (buffers
  saved with the model); ``full_state`` puts the pinned start/goal coordinates back. Each sampler
  returns (states (B, D), network evaluations per context), so the report can count compute.

Every path task here runs from START (-1, 0) to GOAL (1, 0); the pinned coordinates come from there.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from settling.energies.base import Energy
from settling.states import make_state_space

START, GOAL = (-1.0, 0.0), (1.0, 0.0)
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
        pin = self.space.pin(START, GOAL)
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


# --- mode-preserving baselines ---------------------------------------------------------------------
class FreeStateModel(nn.Module):
    """Shared plumbing: the state space, the free-coordinate mask and the standardisation."""

    def __init__(self, state: str, n_waypoints: int, n_knots, n_features: int):
        super().__init__()
        self.space = make_state_space(state, n_waypoints, n_knots)
        pin = self.space.pin(START, GOAL)
        self.register_buffer("free", ~pin.mask, persistent=False)
        self.register_buffer("pinned_values", pin.values, persistent=False)
        self.n_free = int(self.free.sum())
        self.state_dim = self.space.dim
        self.n_features = n_features
        self.register_buffer("loc", torch.zeros(self.n_free))
        self.register_buffer("scale", torch.ones(self.n_free))

    def set_normaliser(self, states: torch.Tensor) -> None:
        free = states[:, self.free].float()
        self.loc.copy_(free.mean(0))
        self.scale.copy_(free.std(0).clamp_min(1e-3))

    def to_z(self, states: torch.Tensor) -> torch.Tensor:
        return (states[:, self.free].float() - self.loc) / self.scale

    def full_state(self, z: torch.Tensor) -> torch.Tensor:
        out = self.pinned_values.to(torch.float64).expand(z.shape[0], -1).clone()
        out[:, self.free] = (z * self.scale + self.loc).double()
        return out

    @staticmethod
    def feats(context) -> torch.Tensor:
        return (context.features() if hasattr(context, "features") else context).float()


# --- mixture density network ------------------------------------------------------------------------
class MDNProposal(FreeStateModel):
    """p(s | c) = sum_j pi_j N(mu_j, diag sigma_j^2), sigma_j = softplus(.) + sigma_min (a floor)."""

    kind = "mdn"

    def __init__(self, state="spline", n_features=24, components=8, hidden=128, depth=3, activation="silu",
                 sigma_min=1e-2, n_waypoints=64, n_knots=None):
        super().__init__(state, n_waypoints, n_knots, n_features)
        self.hparams = dict(state=state, n_features=n_features, components=components, hidden=hidden, depth=depth,
                            activation=activation, sigma_min=sigma_min, n_waypoints=n_waypoints, n_knots=n_knots)
        self.components, self.sigma_min = int(components), float(sigma_min)
        self.net = mlp(n_features, components * (1 + 2 * self.n_free), hidden, depth, activation)

    def params(self, feats):
        out = self.net(feats)
        J, F = self.components, self.n_free
        log_pi = torch.log_softmax(out[:, :J], dim=1)                                  # (B, J)
        mu = out[:, J:J + J * F].reshape(-1, J, F)
        sigma = nn.functional.softplus(out[:, J + J * F:].reshape(-1, J, F)) + self.sigma_min
        return log_pi, mu, sigma

    def nll(self, feats, z) -> torch.Tensor:
        """(B,) -log p(z | c) in standardised coordinates, via logsumexp (finite for any finite input)."""
        log_pi, mu, sigma = self.params(feats)
        diff = (z[:, None, :] - mu) / sigma
        log_n = -0.5 * diff.pow(2).sum(-1) - sigma.log().sum(-1) - 0.5 * self.n_free * math.log(2 * math.pi)
        return -torch.logsumexp(log_pi + log_n, dim=1)

    @torch.no_grad()
    def best(self, context):
        """The mean of the most probable component."""
        log_pi, mu, _ = self.params(self.feats(context))
        return self.full_state(mu[torch.arange(mu.shape[0]), log_pi.argmax(1)]), 1

    @torch.no_grad()
    def sample(self, context, generator: torch.Generator):
        log_pi, mu, sigma = self.params(self.feats(context))
        j = torch.multinomial(log_pi.exp(), 1, generator=generator).squeeze(1)
        b = torch.arange(mu.shape[0])
        z = mu[b, j] + sigma[b, j] * torch.randn(mu[b, j].shape, generator=generator)
        return self.full_state(z), 1

    def forward(self, context):   # the proposal interface of Settling: the best component
        return self.best(context)[0]


# --- conditional DDPM -------------------------------------------------------------------------------
def cosine_alpha_bar(T: int) -> torch.Tensor:
    """Nichol & Dhariwal's cosine schedule: alpha_bar(t) for t = 0..T (alpha_bar(0) = 1)."""
    s = 0.008
    t = torch.arange(T + 1, dtype=torch.float64) / T
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    return (f / f[0]).clamp(min=1e-5)


def time_embedding(t: torch.Tensor, dim: int = 16) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, dtype=torch.float32) / half)
    arg = t.float()[:, None] * freqs[None]
    return torch.cat((arg.sin(), arg.cos()), dim=1)


class DDPM(FreeStateModel):
    """eps_theta(z_t, t, c) with a cosine schedule over ``steps`` diffusion steps; ancestral sampling."""

    kind = "ddpm"

    def __init__(self, state="spline", n_features=24, steps=50, hidden=256, depth=3, activation="silu",
                 n_waypoints=64, n_knots=None):
        super().__init__(state, n_waypoints, n_knots, n_features)
        self.hparams = dict(state=state, n_features=n_features, steps=steps, hidden=hidden, depth=depth,
                            activation=activation, n_waypoints=n_waypoints, n_knots=n_knots)
        self.T = int(steps)
        if self.T < 1:
            raise ValueError(f"ddpm.steps must be >= 1, got {steps}")
        ab = cosine_alpha_bar(self.T)
        self.register_buffer("alpha_bar", ab.float(), persistent=False)
        self.register_buffer("beta", (1 - ab[1:] / ab[:-1]).clamp(max=0.999).float(), persistent=False)   # beta_1..T
        self.net = mlp(self.n_free + n_features + 16, self.n_free, hidden, depth, activation)

    def eps(self, z, t, feats):
        return self.net(torch.cat((z, feats, time_embedding(t)), dim=1))

    def loss(self, feats, z0, generator) -> torch.Tensor:
        t = torch.randint(1, self.T + 1, (z0.shape[0],), generator=generator)
        noise = torch.randn(z0.shape, generator=generator)
        ab = self.alpha_bar[t][:, None]
        zt = ab.sqrt() * z0 + (1 - ab).sqrt() * noise
        return (self.eps(zt, t, feats) - noise).pow(2).sum(1).mean()

    @torch.no_grad()
    def sample(self, context, generator: torch.Generator):
        feats = self.feats(context)
        z = torch.randn(feats.shape[0], self.n_free, generator=generator)
        for t in range(self.T, 0, -1):
            tt = torch.full((feats.shape[0],), t, dtype=torch.long)
            beta, ab = self.beta[t - 1], self.alpha_bar[t]
            mean = (z - beta / (1 - ab).sqrt() * self.eps(z, tt, feats)) / (1 - beta).sqrt()
            if t > 1:
                var = beta * (1 - self.alpha_bar[t - 1]) / (1 - ab)      # the posterior variance
                z = mean + var.sqrt() * torch.randn(z.shape, generator=generator)
            else:
                z = mean
        return self.full_state(z), self.T


# --- implicit behaviour cloning ---------------------------------------------------------------------
class IBCEnergy(FreeStateModel):
    """E_theta(z, c) trained with InfoNCE against uniform and Langevin-refined negatives (IBC).

    Inference draws ``samples`` uniform candidates in the training box and either runs noisy
    Langevin descent on them (``langevin``) or IBC's derivative-free iterative resampling
    (``dfo``), then returns the lowest-energy candidate.
    """

    kind = "ibc"

    def __init__(self, state="spline", n_features=24, hidden=256, depth=3, activation="silu", n_waypoints=64,
                 n_knots=None, box_pad=0.1):
        super().__init__(state, n_waypoints, n_knots, n_features)
        self.hparams = dict(state=state, n_features=n_features, hidden=hidden, depth=depth, activation=activation,
                            n_waypoints=n_waypoints, n_knots=n_knots, box_pad=box_pad)
        self.box_pad = float(box_pad)
        self.register_buffer("lo", -3 * torch.ones(self.n_free))
        self.register_buffer("hi", 3 * torch.ones(self.n_free))
        self.net = mlp(self.n_free + n_features, 1, hidden, depth, activation)

    def set_normaliser(self, states):
        super().set_normaliser(states)
        z = self.to_z(states)
        span = z.amax(0) - z.amin(0)
        self.lo.copy_(z.amin(0) - self.box_pad * span)
        self.hi.copy_(z.amax(0) + self.box_pad * span)

    def energy(self, z, feats):                 # z (B, S, F), feats (B, Fc) -> (B, S)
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
            raise ValueError(f"ibc inference must be 'langevin' or 'dfo', got {method!r}")
        best = self.energy(z, feats).argmin(1)
        return self.full_state(z[torch.arange(B), best]), evals
