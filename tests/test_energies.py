"""Analytic gradients against central differences; the released stencil against its text."""
import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter1d

from settling.energies import (
    Endpoint,
    EnergySum,
    ObstacleBarrier,
    ProposalAnchor,
    ReleasedSmoothness,
    Smoothness,
)
from settling.energies.base import energy_and_grad
from settling.tasks.geometric.baselines import gaussian_smoothing_matrix
from settling.states import SplineHeights, Waypoints
from settling.tasks.geometric.core import make_contexts
from settling.tasks.paths import GOAL, START


def _state_near_obstacles(space, B=6, seed=0):
    torch.manual_seed(seed)
    if isinstance(space, SplineHeights):
        return 0.25 * torch.randn(B, space.dim, dtype=torch.float64)
    x = torch.linspace(-1, 1, 40, dtype=torch.float64)
    y = 0.2 * torch.randn(B, 40, dtype=torch.float64)
    return torch.stack((x.expand(B, -1) + 0.02 * torch.randn(B, 40, dtype=torch.float64), y), -1).reshape(B, -1)


@pytest.mark.parametrize("space", [SplineHeights(), Waypoints(40)], ids=["spline", "waypoints"])
@pytest.mark.parametrize("make", [
    lambda sp: ObstacleBarrier(sp, 80.0),
    lambda sp: Smoothness(sp, 2.0),
    lambda sp: Endpoint(sp, 50.0, START, GOAL),
    lambda sp: EnergySum([ObstacleBarrier(sp, 80.0), ProposalAnchor(0.05), Smoothness(sp, 0.3)], [1.0, 2.0, 1.0]),
], ids=["barrier", "smoothness", "endpoint", "sum"])
def test_analytic_gradient_equals_central_differences(space, make, central_differences):
    ctx = make_contexts(range(6), 0.08)
    s = _state_near_obstacles(space)
    ctx = ctx.with_anchor(torch.randn_like(s))
    energy = make(space)
    e, g = energy_and_grad(energy, s, ctx)
    torch.testing.assert_close(e, energy(s, ctx))
    g_fd = central_differences(lambda z: energy(z, ctx), s)
    torch.testing.assert_close(g, g_fd, atol=1e-6, rtol=1e-5)
    _, g_auto = energy_and_grad(energy, s, ctx, mode="autograd")
    torch.testing.assert_close(g, g_auto, atol=1e-10, rtol=1e-9)


def test_released_stencil_follows_the_protocol_text():
    """r[0] = r[39] = 0; r[i] = d2[i-1] - 2 d2[i-2] + d2[i-3] for i = 1..38, d2 outside 0..36 read as 0."""
    rng = np.random.default_rng(3)
    s = rng.normal(size=(40, 2))
    d2 = s[2:] - 2 * s[1:-1] + s[:-2]                          # (38, 2)

    def D(j):
        return d2[j] if 0 <= j <= 36 else np.zeros(2)

    r = np.zeros((40, 2))
    for i in range(1, 39):
        r[i] = D(i - 1) - 2 * D(i - 2) + D(i - 3)
    ctx = make_contexts([0], 0.0)
    _, g = ReleasedSmoothness(Waypoints(40), 2.0).energy_and_grad(torch.as_tensor(s).reshape(1, -1), ctx)
    np.testing.assert_allclose(g.reshape(40, 2).numpy(), 2 * 2.0 * r, atol=1e-14)


@pytest.mark.parametrize("sigma", [1.8, 2.0, 0.7])
def test_smoothing_matrix_equals_scipy_gaussian_filter1d(sigma):
    y = np.random.default_rng(4).normal(size=(5, 40))
    G = gaussian_smoothing_matrix(40, sigma)
    np.testing.assert_allclose(y @ G.T, gaussian_filter1d(y, sigma, axis=1, mode="reflect", truncate=4.0), atol=1e-14)
