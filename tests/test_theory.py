"""The paper's theory as properties of the operator: Theorem 1, Lemma 1, Lemma 2, Theorem 2."""
import math

import numpy as np
import torch
from hypothesis import given, settings, strategies as st

from settling.energies import Energy
from settling.envs.geometric import (conditional_mean_path, designated_modes, is_valid, make_contexts)
from settling.operator import settle


def test_theorem1_mean_of_two_valid_modes_is_invalid():
    ctx = make_contexts(range(100), 0.08)
    upper, lower = (torch.as_tensor(m).expand(100, -1, -1) for m in designated_modes())
    mean = torch.as_tensor(conditional_mean_path()).expand(100, -1, -1)
    assert is_valid(upper, ctx).all() and is_valid(lower, ctx).all()
    assert not is_valid(mean, ctx).any()
    # The squared-loss minimiser of the equal mixture is the arithmetic mean (Appendix A, closed form).
    torch.testing.assert_close(mean, 0.5 * (upper + lower))


class RandomSmooth(Energy):
    """E(s) = 0.5 s^T Q s + sum_i a_i cos(w_i . s + p_i): L-smooth with L <= |Q|_2 + sum |a_i| |w_i|^2.

    Q is PSD, so E is bounded below; the cosines make it non-convex.
    """

    def __init__(self, Q, a, W, p, error=None):
        super().__init__()
        self.Q, self.a, self.W, self.p, self.error = Q, a, W, p, error

    @property
    def lipschitz(self):
        return float(torch.linalg.matrix_norm(self.Q, 2) + (self.a.abs() * self.W.pow(2).sum(1)).sum())

    def forward(self, s, context=None):
        return 0.5 * ((s @ self.Q) * s).sum(1) + (self.a * torch.cos(s @ self.W.T + self.p)).sum(1)

    def energy_and_grad(self, s, context=None):
        e, g = Energy.energy_and_grad(self, s, context)
        if self.error is not None:       # Lemma 2: the applied direction is g + e(s), |e| <= delta |g|
            g = g + self.error(g)
        return e, g


def _random_energy(seed, D=4, M=3, error=None):
    gen = torch.Generator().manual_seed(seed)
    A = torch.randn(D, D, generator=gen, dtype=torch.float64)
    Q = A @ A.T / D + 0.1 * torch.eye(D, dtype=torch.float64)
    a = torch.randn(M, generator=gen, dtype=torch.float64)
    W = torch.randn(M, D, generator=gen, dtype=torch.float64)
    p = 2 * math.pi * torch.rand(M, generator=gen, dtype=torch.float64)
    return RandomSmooth(Q, a, W, p, error)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), frac=st.floats(0.05, 0.99))
def test_lemma1_energy_decreases_monotonically_for_step_below_2_over_L(seed, frac):
    energy = _random_energy(seed)
    eta = frac * 2.0 / energy.lipschitz
    s0 = 3.0 * torch.randn(8, 4, generator=torch.Generator().manual_seed(seed + 1), dtype=torch.float64)
    _, stats = settle(s0, None, energy, steps=60, lr=eta)
    diffs = stats.energy[:, 1:] - stats.energy[:, :-1]
    assert (diffs <= 1e-12).all(), float(diffs.max())


def test_lemma1_bound_is_not_vacuous():
    """Far above 2/L the same energies do go up somewhere: the property above can fail."""
    energy = _random_energy(7)
    s0 = 3.0 * torch.randn(8, 4, generator=torch.Generator().manual_seed(8), dtype=torch.float64)
    _, stats = settle(s0, None, energy, steps=60, lr=10.0 / energy.lipschitz)
    assert ((stats.energy[:, 1:] - stats.energy[:, :-1]) > 1e-9).any()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), delta=st.floats(0.0, 0.9), frac=st.floats(0.05, 0.99))
def test_lemma2_inexact_gradient_descent(seed, delta, frac):
    """With |e| <= delta |g| and eta < 2 (1 - delta) / (L (1 + delta)^2), every step decreases E."""
    gen = torch.Generator().manual_seed(seed + 2)

    def error(g):  # a fixed-direction-per-call perturbation of relative size exactly delta
        u = torch.randn(g.shape, generator=gen, dtype=g.dtype)
        return delta * torch.linalg.vector_norm(g, dim=1, keepdim=True) * u / torch.linalg.vector_norm(u, dim=1, keepdim=True)

    energy = _random_energy(seed, error=error)
    L = energy.lipschitz
    eta = frac * 2 * (1 - delta) / (L * (1 + delta) ** 2)
    s0 = 3.0 * torch.randn(8, 4, generator=torch.Generator().manual_seed(seed + 1), dtype=torch.float64)
    _, stats = settle(s0, None, energy, steps=40, lr=eta)
    assert ((stats.energy[:, 1:] - stats.energy[:, :-1]) <= 1e-12).all()


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), mu=st.floats(0.05, 1.0), kappa=st.floats(1.0, 20.0), frac=st.floats(0.1, 1.0))
def test_theorem2_contraction_on_strongly_convex_quadratic(seed, mu, kappa, frac):
    """E = 0.5 (s - s*)^T A (s - s*), eig(A) in [mu, L]: |s_{k+1} - s*| <= (1 - eta mu) |s_k - s*|."""
    D = 5
    rng = np.random.default_rng(seed)
    L = mu * kappa
    Qm, _ = np.linalg.qr(rng.normal(size=(D, D)))
    eig = np.concatenate(([mu, L], rng.uniform(mu, L, D - 2)))
    A = torch.as_tensor(Qm @ np.diag(eig) @ Qm.T)
    s_star = torch.as_tensor(rng.normal(size=(1, D)))

    class Quadratic(Energy):
        def forward(self, s, context=None):
            d = s - s_star
            return 0.5 * ((d @ A) * d).sum(1)

    eta = frac / L
    s0 = torch.as_tensor(rng.normal(size=(6, D))) * 5
    _, stats = settle(s0, None, Quadratic(), steps=30, lr=eta, record=True)
    dist = torch.linalg.vector_norm(stats.trajectory - s_star, dim=2)          # (K+1, B)
    ratio = dist[1:] / dist[:-1].clamp_min(1e-300)
    assert (ratio[dist[:-1] > 1e-6] <= (1 - eta * mu) + 1e-9).all()  # below 1e-6 rounding dominates
