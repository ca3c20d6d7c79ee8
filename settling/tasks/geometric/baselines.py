"""The paper's comparison operators on its geometric task, batched, as released (docs/protocol.md).

- ``mean_aggregate``: the arithmetic mean of the two designated modes (y = 0).
- ``stochastic_denoise``: Gaussian smoothing + obstacle/endpoint gradient + decaying noise.
- ``direct_descent``: unguided gradient descent from noise through the settling operator, with
  the released shifted smoothness stencil (``exact=False``) or its true gradient (``exact=True``).

Each is a ``Method`` of the paper's task: ``method(contexts) -> MethodOutput`` with the
waypoints (B, N, 2) and, for the iterative ones, an ``energy`` history (B, steps + 1) in
``info`` for the convergence figure. Their random streams are named by the context seeds
(i + 10000, i + 20000), so they take no generator.
"""
from __future__ import annotations

import numpy as np
import torch

from settling.energies.analytic import (
    Endpoint,
    ObstacleBarrier,
    ReleasedSmoothness,
    Smoothness,
)
from settling.energies.base import EnergySum, energy_and_grad
from settling.methods.base import Method, MethodOutput
from settling.operator import settle
from settling.states import Waypoints
from settling.tasks.geometric.core import (
    ENERGY_RADIUS,
    GeometricContext,
    conditional_mean_path,
    waypoint_x,
)
from settling.tasks.paths import GOAL, START


def gaussian_smoothing_matrix(n: int, sigma: float, truncate: float = 4.0) -> np.ndarray:
    """(n, n) matrix G with G @ y == scipy.ndimage.gaussian_filter1d(y, sigma, mode='reflect')."""
    radius = int(truncate * float(sigma) + 0.5)
    offsets = np.arange(-radius, radius + 1)
    w = np.exp(-0.5 * offsets**2 / float(sigma) ** 2)
    w /= w.sum()
    G = np.zeros((n, n))
    for i in range(n):
        j = i + offsets
        # 'reflect' repeats the edge sample: index -1 -> 0, -2 -> 1, n -> n-1, n+1 -> n-2.
        j = np.where(j < 0, -j - 1, j)
        j = np.where(j >= n, 2 * n - j - 1, j)
        np.add.at(G[i], j, w)
    return G


def _pin_endpoints(s: torch.Tensor) -> torch.Tensor:
    s = s.clone()
    s[:, 0] = s.new_tensor(START)
    s[:, -1] = s.new_tensor(GOAL)
    return s


class PaperBaseline(Method):
    """A baseline of the paper's task, its released constants as keyword defaults of ``run``."""

    tasks = ("geometric",)

    def __init__(self, **params):
        self.params = params

    def __call__(self, contexts, generator=None) -> MethodOutput:
        return self.run(contexts, **self.params)


class MeanAggregate(PaperBaseline):
    """The arithmetic mean of the two designated modes: the squared-loss answer, y = 0."""

    @staticmethod
    def run(ctx: GeometricContext, n_waypoints: int = 40) -> MethodOutput:
        path = torch.as_tensor(conditional_mean_path(n_waypoints), dtype=ctx.centres.dtype, device=ctx.centres.device)
        wp = path.expand(len(ctx), -1, -1).clone()
        return MethodOutput(wp, torch.zeros(len(ctx), dtype=torch.bool, device=wp.device))


class StochasticDenoise(PaperBaseline):
    """Gaussian smoothing + obstacle/endpoint gradient + decaying noise, 100 steps, as released."""

    @staticmethod
    def run(ctx, **kw) -> MethodOutput:
        return stochastic_denoise(ctx, **kw)


class DirectDescent(PaperBaseline):
    """Gradient descent from noise on barrier + endpoint + smoothness; ``exact=False`` is the
    released shifted smoothness stencil, ``exact=True`` its true gradient."""

    @staticmethod
    def run(ctx, **kw) -> MethodOutput:
        return direct_descent(ctx, **kw)


def stochastic_denoise(ctx: GeometricContext, *, steps: int = 100, lr: float = 0.04, init_std: float = 0.9,
                       noise_scale: float = 0.9 * 0.45, decay: float = 0.94, smooth_sigma: float = 1.8,
                       lam_obs: float = 25.0, lam_end: float = 30.0, seed_offset: int = 10000,
                       n_waypoints: int = 40) -> MethodOutput:
    dtype, device = ctx.centres.dtype, ctx.centres.device
    B, N = len(ctx), n_waypoints
    x = waypoint_x(N)
    # The released per-context stream, drawn exactly as released: init, then one (N, 2) draw per step.
    init = np.empty((B, N, 2))
    noise = np.empty((steps, B, N, 2))
    for b, seed in enumerate(ctx.seeds.tolist()):
        rng = np.random.default_rng(seed + seed_offset)
        init[b] = rng.normal(0.0, init_std, (N, 2))
        scale = noise_scale
        for k in range(steps):
            noise[k, b] = rng.normal(0.0, scale, (N, 2))
            scale *= decay
    noise[:, :, :, 0] = 0.0
    noise[:, :, [0, -1], :] = 0.0
    init[:, :, 0] = x
    G = torch.as_tensor(gaussian_smoothing_matrix(N, smooth_sigma), dtype=dtype, device=device)
    noise = torch.as_tensor(noise, dtype=dtype, device=device)
    space = Waypoints(N)
    energy = EnergySum([ObstacleBarrier(space, lam_obs, radius=ENERGY_RADIUS), Endpoint(space, lam_end, START, GOAL)])

    s = _pin_endpoints(torch.as_tensor(init, dtype=dtype, device=device))   # (B, N, 2)
    history = s.new_empty(B, steps + 1)
    for k in range(steps):
        s = torch.stack((s[..., 0], s[..., 1] @ G.T), dim=-1)                   # smooth the y column
        e, g = energy_and_grad(energy, space.encode(s), ctx)
        history[:, k] = e
        s = s - lr * space.decode(g) + noise[k]
        s = _pin_endpoints(s)
    history[:, steps] = energy(space.encode(s), ctx)
    diverged = ~(torch.isfinite(s).flatten(1).all(1) & torch.isfinite(history).all(1))
    return MethodOutput(s, diverged, grad_evals=steps, info={"energy": history})


def direct_descent(ctx: GeometricContext, *, exact: bool = False, steps: int = 180, lr: float = 0.008,
                   clip: float = 3.0, init_std: float = 0.4, lam_obs: float = 80.0, lam_end: float = 50.0,
                   lam_smooth: float = 2.0, final_smooth_sigma: float = 2.0, seed_offset: int = 20000,
                   n_waypoints: int = 40) -> MethodOutput:
    dtype, device = ctx.centres.dtype, ctx.centres.device
    N = n_waypoints
    init = np.stack([np.random.default_rng(seed + seed_offset).normal(0.0, init_std, (N, 2))
                     for seed in ctx.seeds.tolist()])
    init[:, :, 0] = waypoint_x(N)
    space = Waypoints(N, start=START, goal=GOAL)
    smooth = (Smoothness if exact else ReleasedSmoothness)(space, lam_smooth)
    energy = EnergySum([ObstacleBarrier(space, lam_obs, radius=ENERGY_RADIUS), Endpoint(space, lam_end, START, GOAL), smooth])
    s0 = space.encode(_pin_endpoints(torch.as_tensor(init, dtype=dtype, device=device)))
    s, stats = settle(s0, ctx, energy, steps=steps, lr=lr, clip=clip, pin=space.pin)
    wp = space.decode(s)
    G = torch.as_tensor(gaussian_smoothing_matrix(N, final_smooth_sigma), dtype=dtype, device=device)
    wp = _pin_endpoints(torch.stack((wp[..., 0], wp[..., 1] @ G.T), dim=-1))
    return MethodOutput(wp, stats.diverged, grad_evals=steps, info={"energy": stats.energy})
