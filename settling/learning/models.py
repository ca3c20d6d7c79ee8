"""Every learned model, task-free: they read a context only through ``context.features()``.

How a model reads the features is its ``encoder``:

- ``flat`` (the default): the feature vector as it is, into an MLP. A flat model is built for a
  fixed width; a slalom context with fewer obstacle slots is zero-padded, one with more real
  obstacles is refused (``Unsupported``), since the model has no weights for them.
- ``set``: the features as a set of obstacles, 4 numbers each [x, y, r, mask] (slalom's layout),
  through ``SetEncoder``: permutation-invariant, masked, defined for any number of obstacles.

- ``MLPProposal`` pi_phi(c) -> state, trained with squared loss (the mean-seeking proposal);
- ``MLPCritic`` E_theta(s, c) -> (B,), trained with the margin loss: it plugs into ``Settling``
  as an energy;
- ``CompositionalCritic`` E(s, c) = sum_k phi(path in the frame of obstacle k) + psi(path): one
  shared obstacle potential summed over the obstacles, plus a path-quality term, for any K;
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
from settling.errors import Unsupported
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


# --- context encoders -------------------------------------------------------------------------------
def features_of(context) -> torch.Tensor:
    return context.features() if hasattr(context, "features") else context


class FlatEncoder(nn.Module):
    """The features as they are, (B, n_features). Wider slalom features are accepted only when the
    extra slots are padding (all zero); narrower ones are zero-padded."""

    def __init__(self, n_features: int):
        super().__init__()
        self.n_features = self.out_dim = int(n_features)

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        F, n = feats.shape[1], self.n_features
        if F == n:
            return feats
        if F < n:
            return torch.cat((feats, feats.new_zeros(feats.shape[0], n - F)), 1)
        if bool((feats[:, n:] != 0).any()):
            raise Unsupported(f"a flat model reads {n} context features ({n // 4} obstacle slots); these contexts "
                              f"have {F} ({F // 4} slots) with real obstacles beyond slot {n // 4}")
        return feats[:, :n]


class SetEncoder(nn.Module):
    """A set of obstacles [x, y, r, mask] (B, 4K) -> (B, 2 width), for any K (DeepSets).

    Each obstacle is a token: an MLP of (x, 4y, 8r) and of its gaps to the previous and the next
    obstacle in x order (0 at the ends), so a token knows its neighbours; the tokens are pooled by a
    masked mean and a masked max, both bounded whatever K is. Padding never enters, so the output
    depends neither on it nor on the order of the slots beyond the x order the gaps are read in.
    (Attention pooling reached the same MDN likelihood with a forward and backward pass about 5x as
    slow on a CPU: its small batched matmuls.)
    """

    def __init__(self, width: int = 64, depth: int = 2, activation: str = "silu"):
        super().__init__()
        self.token = mlp(7, width, width, depth, activation)
        self.register_buffer("in_scale", torch.tensor([1.0, 4.0, 8.0]), persistent=False)
        self.out_dim = 2 * width

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        B = feats.shape[0]
        if feats.shape[1] % 4:
            raise Unsupported(f"a set encoder reads 4 features per obstacle; got {feats.shape[1]} features")
        o = feats.reshape(B, -1, 4)
        real = o[..., 3] > 0                                                     # (B, K)
        if bool((~real).all(1).any()):
            raise Unsupported("a set encoder needs at least one obstacle per context")
        # x order among the real obstacles (padding last), then each one's gaps to its neighbours.
        key = torch.where(real, o[..., 0], torch.full_like(o[..., 0], float("inf")))
        order = key.argsort(1)
        xyr = torch.gather(o[..., :3], 1, order[..., None].expand(-1, -1, 3)) * self.in_scale
        m = torch.gather(real, 1, order).to(feats.dtype)
        # gap j: obstacle j+1 minus obstacle j, 0 unless both are real; obstacle j's previous gap is j-1, next is j
        gaps = (xyr[:, 1:, :2] - xyr[:, :-1, :2]) * (m[:, 1:] * m[:, :-1])[..., None]  # (B, K-1, 2)
        end = xyr.new_zeros(B, 1, 2)
        h = self.token(torch.cat((xyr, torch.cat((end, gaps), 1), torch.cat((gaps, end), 1)), -1))  # (B, K, width)
        mean = (h * m[..., None]).sum(1) / m.sum(1, keepdim=True)
        mx = h.masked_fill(m[..., None] <= 0, float("-inf")).amax(1)
        return torch.cat((mean, mx), 1)


def make_encoder(kind: str, n_features: int, width: int = 64) -> nn.Module:
    if kind == "flat":
        return FlatEncoder(n_features)
    if kind == "set":
        return SetEncoder(width)
    raise ValueError(f"encoder must be 'flat' or 'set', got {kind!r}")


class MLPProposal(nn.Module):
    """pi_phi(c): context features (B, F) -> state (B, D); pinned coordinates come from the state space."""

    kind = "proposal"

    def __init__(self, state: str = "spline", n_features: int = 2, hidden: int = 64, depth: int = 2,
                 activation: str = "silu", n_waypoints: int = 40, n_knots: int | None = None,
                 encoder: str = "flat", encoder_width: int = 64):
        super().__init__()
        self.hparams = dict(state=state, n_features=n_features, hidden=hidden, depth=depth, activation=activation,
                            n_waypoints=n_waypoints, n_knots=n_knots, encoder=encoder, encoder_width=encoder_width)
        self.space = make_state_space(state, n_waypoints, n_knots)
        pin = self.space.pin(START, GOAL)
        self.register_buffer("free", ~pin.mask, persistent=False)
        self.register_buffer("pinned_values", pin.values, persistent=False)
        self.encoder = make_encoder(encoder, n_features, encoder_width)
        self.net = mlp(self.encoder.out_dim, int(self.free.sum()), hidden, depth, activation)
        self.state_dim = self.space.dim

    def forward(self, context) -> torch.Tensor:
        feats = features_of(context)
        out = self.pinned_values.to(feats.dtype).expand(feats.shape[0], -1).clone()   # (B, D)
        h = self.encoder(feats.to(next(self.net.parameters()).dtype))
        out[:, self.free] = self.net(h).to(feats.dtype)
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
        self.encoder = FlatEncoder(n_features)
        self.net = mlp(self.state_dim + n_features, 1, hidden, depth, activation)

    def forward(self, state, context) -> torch.Tensor:
        dtype = next(self.net.parameters()).dtype
        feats = self.encoder(features_of(context).to(dtype))
        return self.net(torch.cat((state.to(dtype), feats), dim=-1)).squeeze(-1).to(state.dtype)


class CompositionalCritic(Energy):
    """E(s, c) = sum_k sum_n w(d_nk) phi(waypoint n in the frame of obstacle k) + psi(path).

    - phi: one small MLP shared by every obstacle, of (dx / r, dy / r, (d - r) / scale, r / 0.1),
      where (dx, dy) is the waypoint relative to the obstacle's centre, d its distance and r the
      radius. w is a compact smooth window in the edge distance d - r: 1 inside the obstacle, 0
      beyond ``reach`` (C1 at both ends), so an obstacle only acts near itself and the energy of a
      context is the sum of its obstacles' potentials, for any K, in any order.
    - psi: a learned path-quality term: softplus(a) * tension (sum |w_{n+1} - w_n|^2 (N - 1)) plus
      sum_n rho(segment n (N - 1)), rho a small MLP of each segment's (dx, dy).
    Only (waypoint, obstacle) pairs that can fall inside the window are evaluated (on a spline state,
    the run of waypoints within max_radius + reach of the obstacle in x). Reads slalom's features
    [x, y, r, mask] per obstacle; a radius above ``max_radius`` is refused.
    """

    kind = "critic"

    def __init__(self, state: str = "spline", n_features: int = 24, hidden: int = 64, depth: int = 2,
                 activation: str = "silu", n_waypoints: int = 64, n_knots: int | None = None, reach: float = 0.1,
                 scale: float = 0.05, quality_hidden: int = 32, max_radius: float = 0.15):
        super().__init__()
        if activation in ("relu",):
            raise ValueError("the critic needs a smooth activation (silu, softplus, tanh, gelu)")
        self.hparams = dict(state=state, n_features=n_features, hidden=hidden, depth=depth, activation=activation,
                            n_waypoints=n_waypoints, n_knots=n_knots, reach=reach, scale=scale,
                            quality_hidden=quality_hidden, max_radius=max_radius)
        self.space = make_state_space(state, n_waypoints, n_knots)
        self.state_dim = self.space.dim
        self.reach, self.scale = float(reach), float(scale)
        self.phi = mlp(4, 1, hidden, depth, activation)
        self.max_radius = float(max_radius)
        if self.space.fixed_x:   # waypoints per obstacle window: the widest obstacle (r <= max_radius) plus reach, each side
            self.window = int(math.ceil(2 * (self.max_radius + self.reach) / (2.0 / (n_waypoints - 1)))) + 2
        self.rho = mlp(2, 1, quality_hidden, 2, activation)
        self.tension_weight = nn.Parameter(torch.zeros(()))

    def _pairs(self, wp: torch.Tensor, c: torch.Tensor, r: torch.Tensor, real: torch.Tensor):
        """(dx, dy, r, usable) of the (obstacle, waypoint) pairs that can fall inside the window.

        On a spline state the waypoints' x is fixed, so the waypoints within r + reach of an obstacle
        in x are known from the context alone: a fixed-size run of them per obstacle is gathered, and
        nothing else is computed (about 4x fewer pairs than all of them, and no data-dependent
        shapes). Otherwise every pair is used."""
        B, N, _ = wp.shape
        if self.space.fixed_x:
            if bool((real & (r > self.max_radius)).any()):
                raise Unsupported(f"the compositional critic was built for radii <= max_radius={self.max_radius}; "
                                  f"these contexts have radius {float(r[real].max()):.3f}")
            x = wp[0, :, 0]
            dx_grid = (x[-1] - x[0]) / (N - 1)
            first = torch.floor((c[..., 0] - r - self.reach - x[0]) / dx_grid).long()      # (B, K)
            idx = first[..., None] + torch.arange(self.window, device=wp.device)            # (B, K, W)
            inside = (idx >= 0) & (idx < N)
            idx = idx.clamp(0, N - 1)
            px = x[idx]
            py = torch.gather(wp[..., 1], 1, idx.flatten(1)).reshape(idx.shape)
            usable = inside & real[..., None]
            return px - c[..., 0:1], py - c[..., 1:2], r[..., None].expand_as(px), usable
        dx = wp[:, None, :, 0] - c[..., 0:1]                                                # (B, K, N)
        dy = wp[:, None, :, 1] - c[..., 1:2]
        return dx, dy, r[..., None].expand_as(dx), real[..., None].expand_as(dx)

    def obstacle_energy(self, wp: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        """(B,) sum over (waypoint, obstacle) pairs of w * phi, for waypoints (B, N, 2)."""
        B = wp.shape[0]
        if feats.shape[1] % 4:
            raise Unsupported(f"the compositional critic reads 4 features per obstacle; got {feats.shape[1]}")
        o = feats.reshape(B, -1, 4)
        c, r, real = o[..., :2], o[..., 2], o[..., 3] > 0
        rs = torch.where(real, r, torch.ones_like(r))                 # padding: any positive radius, masked below
        dx, dy, rr, usable = self._pairs(wp, c, rs, real)
        d = torch.sqrt(dx * dx + dy * dy + 1e-12)
        edge = d - rr
        x = torch.stack((dx / rr, dy / rr, edge / self.scale, rr / 0.1), -1)
        u = (edge.clamp(min=0.0) / self.reach).clamp(max=1.0)
        w = (1 - u * u) ** 2 * usable.to(wp.dtype)                     # 1 inside, 0 at reach (C1), 0 if unusable
        return (w * self.phi(x).squeeze(-1)).flatten(1).sum(1)

    def quality(self, wp: torch.Tensor) -> torch.Tensor:
        n = wp.shape[1] - 1
        seg = torch.diff(wp, dim=1) * n                                           # (B, N-1, 2)
        tension = seg.pow(2).sum(-1).mean(1)
        return nn.functional.softplus(self.tension_weight) * tension + self.rho(seg).squeeze(-1).sum(1) / n

    def forward(self, state, context) -> torch.Tensor:
        dtype = self.tension_weight.dtype
        feats = features_of(context).to(dtype)
        wp = self.space.decode(state.to(self.space.basis.dtype if hasattr(self.space, "basis") else state.dtype))
        wp = wp.to(dtype)
        return (self.obstacle_energy(wp, feats) + self.quality(wp)).to(state.dtype)


# --- mode-preserving baselines ---------------------------------------------------------------------
class FreeStateModel(nn.Module):
    """Shared plumbing: the state space, the free-coordinate mask and the standardisation."""

    def __init__(self, state: str, n_waypoints: int, n_knots, n_features: int, encoder: str = "flat",
                 encoder_width: int = 64):
        super().__init__()
        self.encoder = make_encoder(encoder, n_features, encoder_width)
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

    def encode(self, feats: torch.Tensor) -> torch.Tensor:
        """Raw features (B, F) -> the encoded context (B, encoder.out_dim) the network reads, in its dtype."""
        return self.encoder(feats.to(next(self.net.parameters()).dtype))

    def feats(self, context) -> torch.Tensor:
        """The encoded context of a context (or of its raw features)."""
        return self.encode(features_of(context))


# --- mixture density network ------------------------------------------------------------------------
class MDNProposal(FreeStateModel):
    """p(s | c) = sum_j pi_j N(mu_j, diag sigma_j^2), sigma_j = softplus(.) + sigma_min (a floor)."""

    kind = "mdn"

    def __init__(self, state="spline", n_features=24, components=8, hidden=128, depth=3, activation="silu",
                 sigma_min=1e-2, n_waypoints=64, n_knots=None, encoder="flat", encoder_width=64):
        super().__init__(state, n_waypoints, n_knots, n_features, encoder, encoder_width)
        self.hparams = dict(state=state, n_features=n_features, components=components, hidden=hidden, depth=depth,
                            activation=activation, sigma_min=sigma_min, n_waypoints=n_waypoints, n_knots=n_knots,
                            encoder=encoder, encoder_width=encoder_width)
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
                 n_waypoints=64, n_knots=None, encoder="flat", encoder_width=64):
        super().__init__(state, n_waypoints, n_knots, n_features, encoder, encoder_width)
        self.hparams = dict(state=state, n_features=n_features, steps=steps, hidden=hidden, depth=depth,
                            activation=activation, n_waypoints=n_waypoints, n_knots=n_knots, encoder=encoder,
                            encoder_width=encoder_width)
        self.T = int(steps)
        if self.T < 1:
            raise ValueError(f"ddpm.steps must be >= 1, got {steps}")
        ab = cosine_alpha_bar(self.T)
        self.register_buffer("alpha_bar", ab.float(), persistent=False)
        self.register_buffer("beta", (1 - ab[1:] / ab[:-1]).clamp(max=0.999).float(), persistent=False)   # beta_1..T
        self.net = mlp(self.n_free + self.encoder.out_dim + 16, self.n_free, hidden, depth, activation)

    def eps(self, z, t, h):
        """The noise prediction at z_t for an encoded context h."""
        return self.net(torch.cat((z, h, time_embedding(t)), dim=1))

    def loss(self, feats, z0, generator) -> torch.Tensor:
        feats = self.encode(feats)
        t = torch.randint(1, self.T + 1, (z0.shape[0],), generator=generator)
        noise = torch.randn(z0.shape, generator=generator)
        ab = self.alpha_bar[t][:, None]
        zt = ab.sqrt() * z0 + (1 - ab).sqrt() * noise
        return (self.eps(zt, t, feats) - noise).pow(2).sum(1).mean()

    def timesteps(self, steps: int | None = None) -> list[int]:
        """The denoising timesteps, descending: all T, or ``steps`` of them spread evenly over 1..T
        (respacing, Nichol & Dhariwal 2021: the same model, fewer network evaluations)."""
        if steps is None or steps == self.T:
            return list(range(self.T, 0, -1))
        if not 1 <= steps <= self.T:
            raise ValueError(f"denoising steps must be in 1..{self.T} (the model's diffusion steps), got {steps}")
        return sorted({int(round(float(x))) for x in torch.linspace(1, self.T, steps)}, reverse=True)

    @torch.no_grad()
    def sample(self, context, generator: torch.Generator, steps: int | None = None):
        """Ancestral sampling over ``timesteps(steps)``; returns (states, network evaluations per context)."""
        h = self.feats(context)
        ts = self.timesteps(steps)
        z = torch.randn(h.shape[0], self.n_free, generator=generator)
        for i, t in enumerate(ts):
            t_prev = ts[i + 1] if i + 1 < len(ts) else 0
            ab, ab_prev = self.alpha_bar[t], self.alpha_bar[t_prev]
            # consecutive steps use the schedule's own beta_t (computed in float64), as the full sampler always did
            beta = self.beta[t - 1] if t_prev == t - 1 else (1 - ab / ab_prev).clamp(max=0.999)
            tt = torch.full((h.shape[0],), t, dtype=torch.long)
            mean = (z - beta / (1 - ab).sqrt() * self.eps(z, tt, h)) / (1 - beta).sqrt()
            if t_prev > 0:
                var = beta * (1 - ab_prev) / (1 - ab)                     # the posterior variance
                z = mean + var.sqrt() * torch.randn(z.shape, generator=generator)
            else:
                z = mean
        return self.full_state(z), len(ts)


# --- implicit behaviour cloning ---------------------------------------------------------------------
class IBCEnergy(FreeStateModel):
    """E_theta(z, c) trained with InfoNCE against uniform and Langevin-refined negatives (IBC).

    Inference draws ``samples`` uniform candidates in the training box and either runs noisy
    Langevin descent on them (``langevin``) or IBC's derivative-free iterative resampling
    (``dfo``), then returns the lowest-energy candidate.
    """

    kind = "ibc"

    def __init__(self, state="spline", n_features=24, hidden=256, depth=3, activation="silu", n_waypoints=64,
                 n_knots=None, box_pad=0.1, encoder="flat", encoder_width=64):
        super().__init__(state, n_waypoints, n_knots, n_features, encoder, encoder_width)
        self.hparams = dict(state=state, n_features=n_features, hidden=hidden, depth=depth, activation=activation,
                            n_waypoints=n_waypoints, n_knots=n_knots, box_pad=box_pad, encoder=encoder,
                            encoder_width=encoder_width)
        self.box_pad = float(box_pad)
        self.register_buffer("lo", -3 * torch.ones(self.n_free))
        self.register_buffer("hi", 3 * torch.ones(self.n_free))
        self.net = mlp(self.n_free + self.encoder.out_dim, 1, hidden, depth, activation)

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
            raise ValueError(f"ibc inference must be 'langevin' or 'dfo', got {method!r}")
        best = self.energy(z, feats).argmin(1)
        return self.full_state(z[torch.arange(B), best]), evals
