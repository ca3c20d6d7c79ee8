"""The paper's theory as properties of the operator: Theorem 1, Lemma 1, Lemma 2, Theorem 2.

Lemma 1 and Lemma 2 are checked on an energy whose smoothness constant is known exactly and is
reached where the runs end, so the step-size bounds are tight: a step 1.3 times too large, a
gradient with one component's sign flipped, or a step too small to deliver the guaranteed
decrease all fail the same checks (``test_*_checks_fail_on_broken_operators``).
"""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from settling.energies import Energy
from settling.operator import settle
from settling.tasks.geometric.core import conditional_mean_path, designated_modes, is_valid, make_contexts


# --- Theorem 1: the squared-loss minimiser of a two-mode mixture -----------------------------------
def _squared_loss_minimiser(y1: np.ndarray, y2: np.ndarray, lam: float) -> np.ndarray:
    """argmin over a free path y of the expected squared loss under p = lam d(y1) + (1 - lam) d(y2),
    found numerically (L-BFGS from the zero path; the risk and its gradient by autograd)."""
    a, b = torch.as_tensor(y1).flatten(), torch.as_tensor(y2).flatten()

    def risk(x):
        y = torch.as_tensor(x).requires_grad_(True)
        r = lam * (a - y).pow(2).sum() + (1 - lam) * (b - y).pow(2).sum()
        (g,) = torch.autograd.grad(r, y)
        return float(r.detach()), g.numpy()

    res = minimize(risk, np.zeros(a.numel()), jac=True, method="L-BFGS-B",
                   options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 1000})
    assert res.success, res.message
    return res.x.reshape(y1.shape)


@pytest.mark.parametrize("lam", [0.37, 0.45, 0.5, 0.55, 0.63])
def test_theorem1_squared_loss_minimiser_is_the_weighted_mean_and_is_invalid(lam):
    ctx = make_contexts(range(100), 0.08)
    upper, lower = designated_modes()
    assert is_valid(torch.as_tensor(upper).expand(100, -1, -1), ctx).all()
    assert is_valid(torch.as_tensor(lower).expand(100, -1, -1), ctx).all()
    y_star = _squared_loss_minimiser(upper, lower, lam)
    # The minimiser is the convex interpolation lam y1 + (1 - lam) y2 (Theorem 1) ...
    np.testing.assert_allclose(y_star, lam * upper + (1 - lam) * lower, atol=1e-8)
    if lam == 0.5:
        np.testing.assert_allclose(y_star, conditional_mean_path(), atol=1e-8)
    # ... and it leaves the valid set in every context, though both modes are valid (for these
    # contexts the interpolation is invalid everywhere for lam in [0.36, 0.64]).
    assert not is_valid(torch.as_tensor(y_star).expand(100, -1, -1), ctx).any()


@pytest.mark.parametrize("lam", [0.1, 0.9])
def test_theorem1_near_one_mode_the_minimiser_stays_valid(lam):
    """The theorem is conditional: with most of the mass on one mode the interpolation, and so the
    minimiser, stays clear of the obstacles. The validity rule is not simply rejecting minimisers."""
    ctx = make_contexts(range(100), 0.08)
    upper, lower = designated_modes()
    y_star = _squared_loss_minimiser(upper, lower, lam)
    np.testing.assert_allclose(y_star, lam * upper + (1 - lam) * lower, atol=1e-8)
    assert is_valid(torch.as_tensor(y_star).expand(100, -1, -1), ctx).all()


def test_theorem1_minimiser_beats_both_modes_and_every_valid_path_between_them():
    """Squared loss prefers the invalid mean: at lam = 1/2 its risk is |y1 - y2|^2 / 4, half that of
    either mode, and every other path y pays |y - mean|^2 more (the bias-variance identity), so every
    valid path on the segment between the modes has a higher risk."""
    upper, lower = designated_modes()
    ctx = make_contexts([0], 0.08)

    def risk(y):
        return 0.5 * ((upper - y) ** 2).sum() + 0.5 * ((lower - y) ** 2).sum()

    mean = _squared_loss_minimiser(upper, lower, 0.5)
    gap2 = ((upper - lower) ** 2).sum()
    assert risk(mean) == pytest.approx(gap2 / 4, rel=1e-10)
    assert risk(upper) == pytest.approx(gap2 / 2, rel=1e-10)
    n_valid = 0
    for t in np.linspace(0, 1, 101):
        y = t * upper + (1 - t) * lower
        assert risk(y) == pytest.approx(risk(mean) + ((y - mean) ** 2).sum(), rel=1e-10)
        if is_valid(torch.as_tensor(y)[None], ctx).item():
            n_valid += 1
            assert risk(y) > risk(mean) * 1.05
    assert n_valid >= 50                # the test is not vacuous: most of the segment is valid


# --- an energy with an exact smoothness constant ---------------------------------------------------
class CosineWell(Energy):
    """E(s) = sum_j c_j [x_j^2 / 2 - beta cos x_j], x = U^T s, U orthogonal, c_j > 0, beta = 2.

    Its Hessian U diag(c_j (1 + beta cos x_j)) U^T has eigenvalues in [-c_j, 3 c_j], so it is
    L-smooth with L = (1 + beta) max c_j exactly, the curvature at its unique stationary point s = 0
    (x + beta sin x = 0 only at x = 0 for beta < 4.6), where every run below ends. It is non-convex
    (negative curvature where cos x_j < -1/2) and bounded below. ``error(g)``, if given, is added to
    the gradient the operator sees (Lemma 2's g + e); ``value`` and ``grad`` stay exact.
    """

    beta = 2.0

    def __init__(self, U, c, error=None):
        super().__init__()
        self.U, self.c, self.error = U, c, error

    @property
    def lipschitz(self) -> float:
        return float((1 + self.beta) * self.c.max())

    def forward(self, s, context=None):
        x = s @ self.U
        return (self.c * (0.5 * x * x - self.beta * torch.cos(x))).sum(-1)

    def grad(self, s):
        x = s @ self.U
        return (self.c * (x + self.beta * torch.sin(x))) @ self.U.T

    def hessian_eigs(self, s):
        return self.c * (1 + self.beta * torch.cos(s @ self.U))          # (..., D)

    def energy_and_grad(self, s, context=None):
        g = self.grad(s)
        if self.error is not None:
            g = g + self.error(g)
        return self.forward(s), g


def _cosine_well(seed, D=4, error=None):
    gen = torch.Generator().manual_seed(seed)
    U, _ = torch.linalg.qr(torch.randn(D, D, generator=gen, dtype=torch.float64))
    c = 0.2 + 1.8 * torch.rand(D, generator=gen, dtype=torch.float64)
    return CosineWell(U, c, error)


def _starts(seed, B=8, D=4):
    return 3.0 * torch.randn(B, D, generator=torch.Generator().manual_seed(seed + 1), dtype=torch.float64)


def test_cosine_well_constant_is_exact_and_reached():
    """The closed forms agree with autograd, and |eig| <= L with the maximum attained at 0."""
    energy = _cosine_well(3)
    s = _starts(3)
    with torch.enable_grad():
        x = s.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(energy(x).sum(), x)
        H = torch.autograd.functional.hessian(lambda v: energy(v[None]).sum(), s[0])
    torch.testing.assert_close(energy.grad(s), g)
    torch.testing.assert_close(torch.linalg.eigvalsh(H), energy.hessian_eigs(s[0]).sort().values)
    grid = torch.linspace(-10, 10, 20001, dtype=torch.float64)[:, None] * energy.U[:, 0]
    assert float(energy.hessian_eigs(grid).abs().max()) <= energy.lipschitz * (1 + 1e-12)
    assert float(energy.hessian_eigs(torch.zeros(1, 4, dtype=torch.float64)).abs().max()) == \
        pytest.approx(energy.lipschitz, rel=1e-12)


# --- Lemma 1 and Lemma 2 as checks of a settle function --------------------------------------------
def _run(settle_fn, energy, s0, eta, steps):
    """E and the exact gradient along the trajectory the operator took (K+1 states)."""
    _, stats = settle_fn(s0, None, energy, steps=steps, lr=eta, record=True)
    traj = stats.trajectory                                                      # (K+1, B, D)
    return traj, energy.forward(traj), energy.grad(traj[:-1])


def descent_violations(settle_fn, energy, s0, eta, steps, delta=0.0):
    """The worst violations of Lemma 2's conclusion (Lemma 1 is delta = 0) along a run:
    ``rise``: max E(s_{k+1}) - E(s_k) (the lemma: < 0);
    ``shortfall``: max of eta [(1 - delta) - L eta (1 + delta)^2 / 2] |g_k|^2 - (E(s_k) - E(s_{k+1}))
    (the proof's guaranteed decrease: <= 0), both relative to E's scale (rounding: ~1e-15);
    ``visited_L``: the largest |Hessian eigenvalue| over the states visited."""
    traj, E, g = _run(settle_fn, energy, s0, eta, steps)
    L = energy.lipschitz
    drop = E[:-1] - E[1:]
    promised = eta * ((1 - delta) - L * eta * (1 + delta) ** 2 / 2) * g.pow(2).sum(-1)
    scale = 1 + E[:-1].abs()
    return {"rise": float((-drop / scale).max()), "shortfall": float(((promised - drop) / scale).max()),
            "visited_L": float(energy.hessian_eigs(traj).abs().max())}


TOL = 1e-12


def check_lemma1(settle_fn, seed, frac, steps=60) -> bool:
    """Lemma 1 at eta = frac * 2 / L: E decreases at every step, by at least eta (1 - L eta / 2) |g|^2."""
    energy = _cosine_well(seed)
    v = descent_violations(settle_fn, energy, _starts(seed), frac * 2.0 / energy.lipschitz, steps)
    return v["rise"] <= TOL and v["shortfall"] <= TOL


def _error_fn(kind, delta, seed):
    """e(g) with |e| = delta |g| exactly: against g (the slowest descent), along g (the longest
    step), or in a random direction drawn afresh at every call."""
    gen = torch.Generator().manual_seed(seed + 2)

    def error(g):
        if kind == "against":
            return -delta * g
        if kind == "along":
            return delta * g
        u = torch.randn(g.shape, generator=gen, dtype=g.dtype)
        u = u / torch.linalg.vector_norm(u, dim=-1, keepdim=True)
        return delta * torch.linalg.vector_norm(g, dim=-1, keepdim=True) * u
    return error


def check_lemma2(settle_fn, seed, delta, frac, kind, steps=40) -> bool:
    """Lemma 2 at eta = frac * 2 (1 - delta) / (L (1 + delta)^2) with |e| = delta |g|: E decreases at
    every step, by at least eta [(1 - delta) - L eta (1 + delta)^2 / 2] |g|^2."""
    energy = _cosine_well(seed, error=_error_fn(kind, delta, seed))
    eta = frac * 2 * (1 - delta) / (energy.lipschitz * (1 + delta) ** 2)
    v = descent_violations(settle_fn, energy, _starts(seed), eta, steps, delta)
    return v["rise"] <= TOL and v["shortfall"] <= TOL


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), frac=st.floats(0.05, 0.99))
def test_lemma1_energy_decreases_by_the_guaranteed_amount_for_step_below_2_over_L(seed, frac):
    assert check_lemma1(settle, seed, frac)


def test_lemma1_runs_reach_the_curvature_L():
    """The runs end where the curvature is L, so the bound 2/L is tight for the region they visit."""
    for seed in (0, 1, 2):
        energy = _cosine_well(seed)
        v = descent_violations(settle, energy, _starts(seed), 0.9 * 2 / energy.lipschitz, 60)
        assert energy.lipschitz * (1 - 1e-3) <= v["visited_L"] <= energy.lipschitz * (1 + 1e-12)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), delta=st.floats(0.0, 0.9), frac=st.floats(0.05, 0.99),
       kind=st.sampled_from(["against", "along", "random"]))
def test_lemma2_inexact_gradient_descent_by_the_guaranteed_amount(seed, delta, frac, kind):
    """|e| = delta |g| against g, along g or in a random direction, and eta below the lemma's bound."""
    assert check_lemma2(settle, seed, delta, frac, kind)


# --- the same checks fail on broken operators -------------------------------------------------------
def scaled_lr(factor):
    """``settle`` with its step size silently multiplied by ``factor``."""
    def broken(state0, context, energy, **kw):
        return settle(state0, context, energy, **{**kw, "lr": kw["lr"] * factor})
    return broken


class _FlipOne(Energy):
    def __init__(self, inner, j):
        super().__init__()
        self.inner, self.j = inner, j

    def forward(self, s, context=None):
        return self.inner(s, context)

    def energy_and_grad(self, s, context=None):
        e, g = self.inner.energy_and_grad(s, context)
        g = g.clone()
        g[:, self.j] = -g[:, self.j]
        return e, g


def flipped_component(j=0):
    """``settle`` whose gradient has the sign of coordinate ``j`` flipped."""
    def broken(state0, context, energy, **kw):
        return settle(state0, context, _FlipOne(energy, j), **kw)
    return broken


SEEDS = range(5)


def test_lemma1_checks_fail_on_broken_operators():
    assert all(check_lemma1(settle, s, 0.9) for s in SEEDS)
    # 1.3 x the step: 1.17 x 2/L, unstable along the top eigenvector near s = 0.
    assert not any(check_lemma1(scaled_lr(1.3), s, 0.9) for s in SEEDS)
    # 0.7 x the step: still monotone, but short of the guaranteed decrease.
    assert not any(check_lemma1(scaled_lr(0.7), s, 0.3) for s in SEEDS)
    # One gradient component flipped: the iteration matrix has a negative eigenvalue.
    assert not any(check_lemma1(flipped_component(0), s, 0.5) for s in SEEDS)


def test_lemma1_monotonicity_alone_with_a_loose_constant_misses_the_step_bug():
    """The earlier test checked only that E does not increase, with a constant ~1.6 x too large.
    At eta = 0.9 * 2 / (1.6 L) the 1.3 x step bug stays below 2/L: E still decreases monotonically on
    every seed, so that test passed. The guaranteed amount catches it (eta (1 - L eta / 2) |g|^2 is
    not delivered when g points along the top eigenvector)."""
    rises, shortfalls = [], []
    for s in SEEDS:
        energy = _cosine_well(s)
        v = descent_violations(scaled_lr(1.3), energy, _starts(s), 0.9 / 1.6 * 2 / energy.lipschitz, 60)
        rises.append(v["rise"])
        shortfalls.append(v["shortfall"])
    assert max(rises) <= TOL
    assert max(shortfalls) > 1e3 * TOL


def test_lemma2_checks_fail_on_broken_operators():
    for kind in ("against", "along", "random"):
        assert all(check_lemma2(settle, s, 0.05, 0.95, kind) for s in SEEDS)
        assert not any(check_lemma2(scaled_lr(1.3), s, 0.05, 0.95, kind) for s in SEEDS), kind
        assert not any(check_lemma2(flipped_component(0), s, 0.3, 0.5, kind) for s in SEEDS), kind
    # A step too small: the adversarial e = -delta g makes the guaranteed amount tight to first order.
    assert all(check_lemma2(settle, s, 0.3, 0.2, "against") for s in SEEDS)
    assert not any(check_lemma2(scaled_lr(0.7), s, 0.3, 0.2, "against") for s in SEEDS)


# --- Theorem 2 ------------------------------------------------------------------------------------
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
