"""The Lemma 2 check of ``settling.alignment``: Hessians, segment constants, barrier crossings and the
lemma's counts, each against an independent fact (numpy eigenvalues, finite differences, brute-force
sampling, values worked out by hand)."""
import numpy as np
import pytest
import torch

from settling.alignment import (
    AlignmentRecorder,
    alignment_report,
    barrier_crossings,
    find_barriers,
    hessian,
    local_lipschitz,
    segment_lipschitz,
)
from settling.energies import EnergySum, ObstacleBarrier, ProposalAnchor
from settling.operator import settle
from settling.states import Pin, make_state_space
from settling.tasks.geometric.core import ENERGY_RADIUS, conditional_mean_path, make_contexts
from settling.tasks.paths import GOAL, START

F64 = torch.float64


def _spd(gen, D, eigs):
    q, _ = torch.linalg.qr(torch.randn(D, D, generator=gen, dtype=F64))
    return q @ torch.diag(torch.tensor(eigs, dtype=F64)) @ q.T


class Quadratic(torch.nn.Module):
    """0.5 s^T A s (+ 0.5 a relu(w.s - b)^2 per hinge): Hessian A + sum a w w^T [w.s > b]."""

    def __init__(self, A, hinges=()):
        super().__init__()
        self.A, self.hinges = A, list(hinges)

    def forward(self, s, context=None):
        e = 0.5 * ((s @ self.A) * s).sum(1)
        for a, w, b in self.hinges:
            e = e + 0.5 * a * torch.relu(s @ w - b).pow(2)
        return e

    def hess(self, s):                                                        # (B, D, D), closed form
        H = self.A.expand(s.shape[0], -1, -1).clone()
        for a, w, b in self.hinges:
            H = H + a * ((s @ w) > b).to(F64)[:, None, None] * torch.outer(w, w)
        return H


# --- the Hessian and its largest |eigenvalue| ------------------------------------------------------
def test_hessian_matches_closed_form_with_free_mask():
    gen = torch.Generator().manual_seed(0)
    D = 6
    w = torch.randn(D, generator=gen, dtype=F64)
    energy = Quadratic(_spd(gen, D, [5.0, 3.0, 1.0, 0.5, -2.0, 0.1]), [(7.0, w, 0.0)])
    s = torch.randn(8, D, generator=gen, dtype=F64)
    free = torch.tensor([0, 1, 1, 1, 0, 1], dtype=F64)
    H = hessian(energy, s, None, free=free)
    ref = energy.hess(s) * free[:, None] * free[None, :]
    torch.testing.assert_close(H, ref, rtol=1e-12, atol=1e-12)
    keep = free.bool().numpy()
    exact = [np.abs(np.linalg.eigvalsh(ref[b].numpy()[np.ix_(keep, keep)])).max() for b in range(8)]
    np.testing.assert_allclose(local_lipschitz(energy, s, None, free=free).numpy(), exact, rtol=1e-12)
    np.testing.assert_allclose(local_lipschitz(energy, s, None, free=free, method="exact").numpy(), exact, rtol=1e-12)
    # the largest |eigenvalue|, also when it is negative
    neg = Quadratic(_spd(gen, D, [-9.0, 3.0, 1.0, 0.5, 0.2, 0.1]))
    assert torch.allclose(local_lipschitz(neg, s, None), torch.full((8,), 9.0, dtype=F64), rtol=1e-12)


def test_power_iteration_is_a_lower_bound_and_auto_switches_to_it():
    gen = torch.Generator().manual_seed(1)
    D = 5
    A = _spd(gen, D, [10.0, 9.5, 9.0, 1.0, 0.5])                              # small gap: slow convergence
    energy = Quadratic(A)
    s = torch.randn(4, D, generator=gen, dtype=F64)
    exact = local_lipschitz(energy, s, None, method="exact")
    assert torch.allclose(exact, torch.full((4,), 10.0, dtype=F64), rtol=1e-12)
    for iters in (1, 3, 10, 30):
        lam = local_lipschitz(energy, s, None, method="power", iters=iters)
        assert (lam <= exact * (1 + 1e-12)).all()                             # from below, at every count
    assert (lam < 0.999 * exact).any()                                        # and still short after 30
    assert torch.allclose(local_lipschitz(energy, s, None, method="power", iters=3000), exact, rtol=1e-6)
    # 'auto' uses power iteration above exact_max_dim free coordinates
    torch.testing.assert_close(local_lipschitz(energy, s, None, iters=3, exact_max_dim=4),
                               local_lipschitz(energy, s, None, iters=3, method="power"))
    with pytest.raises(ValueError, match="method"):
        local_lipschitz(energy, s, None, method="lanczos")


def test_hessian_of_the_barrier_matches_finite_differences_of_its_closed_form_gradient():
    space = make_state_space("spline")
    ctx = make_contexts(range(6), 0.08)
    energy = EnergySum([ObstacleBarrier(space, 80.0, radius=ENERGY_RADIUS), ProposalAnchor(0.05)])
    mean = space.encode(torch.as_tensor(conditional_mean_path())[None]).expand(6, -1)
    gen = torch.Generator().manual_seed(2)
    s = mean + 0.1 * torch.randn(mean.shape, generator=gen, dtype=F64)
    ctx = ctx.with_anchor(mean)
    H = hessian(energy, s, ctx)
    h = 1e-6
    fd = torch.zeros_like(H)
    for j in range(space.dim):
        d = torch.zeros_like(s)
        d[:, j] = h
        fd[:, :, j] = (energy.energy_and_grad(s + d, ctx)[1] - energy.energy_and_grad(s - d, ctx)[1]) / (2 * h)
    # no waypoint within 1e-4 of a barrier radius, so the finite differences do not straddle a jump
    x, y = space.decode_xy(s)
    dist = torch.stack([torch.hypot(x - ctx.centres[:, k, 0:1], y - ctx.centres[:, k, 1:2]) for k in range(2)])
    assert ((dist - ENERGY_RADIUS).abs() > 1e-4).all()
    assert H.abs().max() > 100                                               # the barrier is active here
    torch.testing.assert_close(H, fd, rtol=1e-6, atol=1e-5)


# --- the constant over a segment ------------------------------------------------------------------
def test_segment_constant_sees_curvature_switched_on_along_the_step():
    """E = quadratic + relu(w.s - b)^2, inactive at s and active at s - step: the pointwise constant
    misses the hinge, the segment one is the eigenvalue of A + a w w^T (numpy)."""
    gen = torch.Generator().manual_seed(3)
    D = 4
    A = _spd(gen, D, [2.0, 1.0, 0.5, 0.25])
    w = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=F64)
    energy = Quadratic(A, [(30.0, w, 0.0)])
    s = torch.tensor([[-0.5, 0.1, 0.2, 0.3]], dtype=F64)
    step = torch.tensor([[-1.0, 0.0, 0.0, 0.0]], dtype=F64)                 # w.s goes from -0.5 to 0.5
    on = np.abs(np.linalg.eigvalsh((A + 30.0 * torch.outer(w, w)).numpy())).max()
    assert local_lipschitz(energy, s, None).item() == pytest.approx(2.0, rel=1e-12)
    assert segment_lipschitz(energy, s, step, None, points=2).item() == pytest.approx(on, rel=1e-12)
    per = segment_lipschitz(energy, s, step, None, points=5, per_point=True)[:, 0]
    np.testing.assert_allclose(per.numpy(), [2.0, 2.0, 2.0, on, on], rtol=1e-12)   # t = 0.5 is the kink: off


def test_segment_constant_is_a_lower_bound_unless_the_jumps_are_sampled():
    """Two hinges active together only on t in (0.50, 0.52): even samples miss that window; the
    points beside each crossing (extra_t) find its curvature, the eigenvalue of A + a1 w1 w1^T + a2 w2 w2^T."""
    D = 3
    A = torch.diag(torch.tensor([1.0, 1.0, 1.0], dtype=F64))
    w1, w2 = torch.eye(D, dtype=F64)[0], torch.eye(D, dtype=F64)[0]
    s = torch.zeros(1, D, dtype=F64)
    step = torch.tensor([[-1.0, 0.0, 0.0]], dtype=F64)                      # x = t along the segment
    # hinge 1 active for x > 0.50; hinge 2 = 10 relu(0.52 - x)^2, active for x < 0.52
    energy = Quadratic(A, [(10.0, w1, 0.50), (10.0, -w2, -0.52)])
    both = 1.0 + 10.0 + 10.0
    assert segment_lipschitz(energy, s, step, None, points=33).item() == pytest.approx(11.0, rel=1e-12)
    crossings = torch.tensor([[0.50 - 1e-6, 0.50 + 1e-6, 0.52 - 1e-6, 0.52 + 1e-6]], dtype=F64)
    assert segment_lipschitz(energy, s, step, None, points=33, extra_t=crossings).item() == \
        pytest.approx(both, rel=1e-12)
    # NaN marks "no extra point"
    nan = torch.full((1, 2), float("nan"), dtype=F64)
    assert segment_lipschitz(energy, s, step, None, points=33, extra_t=nan).item() == pytest.approx(11.0)


def _barrier_setup(n=8, seed=4, scale=0.05):
    space = make_state_space("spline", start=START, goal=GOAL)
    barrier = ObstacleBarrier(space, 80.0, radius=ENERGY_RADIUS)
    ctx = make_contexts(range(n), 0.08)
    mean = space.encode(torch.as_tensor(conditional_mean_path())[None]).expand(n, -1)
    gen = torch.Generator().manual_seed(seed)
    interior = space.interior().to(F64)
    s = mean + 0.3 * torch.randn(mean.shape, generator=gen, dtype=F64) * interior
    step = scale * torch.randn(mean.shape, generator=gen, dtype=F64) * interior
    return space, barrier, ctx, s, step, interior


def _active(space, barrier, ctx, s):
    """(B, K, N) bool: waypoint inside the barrier radius of obstacle k (d^2 + eps < r^2)."""
    x, y = space.decode_xy(s)
    x = x.expand_as(y)
    return torch.stack([(x - ctx.centres[:, k, 0:1]) ** 2 + (y - ctx.centres[:, k, 1:2]) ** 2 + barrier.eps
                        < ENERGY_RADIUS ** 2 for k in range(ctx.centres.shape[1])], dim=1)


def test_barrier_crossings_match_brute_force_sampling():
    space, barrier, ctx, s, step, _ = _barrier_setup()
    t_side = barrier_crossings(barrier, s, step, ctx)
    m = t_side.shape[1] // 2
    before, after = t_side[:, :m], t_side[:, m:]
    assert m > 0
    T = 20001
    ts = torch.linspace(0, 1, T, dtype=F64)
    n_found = 0
    for b in range(len(ctx)):
        rows = torch.full((T,), b)
        act = _active(space, barrier, ctx[rows], s[b] - ts[:, None] * step[b])                  # (T, K, N)
        changes = (act[1:] != act[:-1]).flatten(1).sum(1)                     # crossings between samples
        n_brute = int(changes.sum())
        tb = before[b][torch.isfinite(before[b])] + 1e-6
        assert len(tb) == n_brute, (b, len(tb), n_brute)
        n_found += len(tb)
        for t in tb.tolist():
            # the active set differs on the two sides of every reported crossing
            a0 = _active(space, barrier, ctx[[b]], s[[b]] - (t - 1e-6) * step[[b]])
            a1 = _active(space, barrier, ctx[[b]], s[[b]] - (t + 1e-6) * step[[b]])
            assert (a0 != a1).any()
        assert torch.isfinite(after[b]).sum() == len(tb)
    assert n_found >= 4                                                      # the check is not vacuous


def test_segment_constant_with_crossings_matches_a_dense_reference_on_the_barrier():
    _, barrier, ctx, s, step, interior = _barrier_setup(n=12, seed=5, scale=0.03)
    energy = EnergySum([barrier, ProposalAnchor(0.05)])
    ctx = ctx.with_anchor(s)
    extra = barrier_crossings(barrier, s, step, ctx)
    L = segment_lipschitz(energy, s, step, ctx, points=33, free=interior, extra_t=extra)
    plain = segment_lipschitz(energy, s, step, ctx, points=33, free=interior)
    dense = segment_lipschitz(energy, s, step, ctx, points=2049, free=interior)
    at_s = local_lipschitz(energy, s, ctx, free=interior)
    assert (L >= plain).all() and (plain >= at_s).all()
    assert (L >= 0.99 * dense).all() and (dense <= 1.01 * L).all()
    assert (L > 1.01 * at_s).any()                                           # the segment matters here


def test_find_barriers():
    space = make_state_space("spline")
    b = ObstacleBarrier(space, 80.0)
    assert find_barriers(b) == [b]
    assert find_barriers(EnergySum([EnergySum([b, ProposalAnchor(0.1)])])) == [b]
    assert find_barriers(ProposalAnchor(0.1)) == []


# --- the report's lemma counts ----------------------------------------------------------------------
def _record(e_plus, L, **extra):
    """K = 1, B = 4: g = e_0 (unit), g~ = g + 0.5 e_1, so with alpha = 1 delta_cal = 0.5 exactly;
    applied scale 1 and lr 0.2, so eta = 0.2; E(s) = 1."""
    g = torch.zeros(1, 4, 3, dtype=F64)
    g[..., 0] = 1.0
    gl = g.clone()
    gl[..., 1] = 0.5
    ones = torch.ones(1, 4, dtype=F64)
    return {"g_learned": gl, "g": g, "applied_scale": ones, "E_analytic": ones,
            "E_plus": torch.tensor([e_plus], dtype=F64), "E_analytic_next": torch.tensor([e_plus], dtype=F64),
            "E_constraint": ones, "L": torch.full((1, 4), L, dtype=F64), "lr": 0.2,
            **{k: torch.full((1, 4), v, dtype=F64) for k, v in extra.items()}}


def test_report_counts_the_guaranteed_decrease_by_hand():
    # delta = 0.5, L = 1: bound 2 (1 - 0.5) / (1 * 1.5^2) = 0.444 > eta = 0.2, so every state qualifies.
    # Guaranteed drop: eta [(1 - delta) - L eta (1 + delta)^2 / 2] |g|^2 = 0.2 [0.5 - 0.2 * 2.25 / 2] = 0.055.
    # Drops: 0.06 (meets it), 0.05 (decrease, short of it), 0 (no decrease), -0.1 (increase).
    rec = _record([0.94, 0.95, 1.0, 1.1], 1.0, L_start=0.5, L_pointwise=10.0)
    rep = alignment_report(rec, alpha=1.0)
    a = rep["all_steps"]
    assert a["delta_cal"]["median"] == pytest.approx(0.5, abs=1e-12)
    assert a["lemma_step_bound"]["median"] == pytest.approx(2 * 0.5 / 2.25, rel=1e-12)
    lem = a["lemma"]
    assert lem["conditions_held"] == 4 and lem["conditions_failed"] == 0
    assert lem["decreased_when_held"] == 2 and lem["descent_when_held"] == 0.5
    assert lem["guaranteed_decrease_when_held"] == 1
    assert lem["guarantee_shortfall_max"] == pytest.approx(0.055 + 0.1, rel=1e-12)
    # L = 0.5 at the state alone: promised 0.2 [0.5 - 0.5 * 0.2 * 2.25 / 2] = 0.0775; 0.06 falls short.
    pe = a["lemma_pointwise_exact"]
    assert pe["conditions_held"] == 4 and pe["guaranteed_decrease_when_held"] == 0
    # L = 10: bound 0.0444 < 0.2, nothing qualifies.
    assert a["lemma_pointwise"]["conditions_held"] == 0 and a["lemma_pointwise"]["conditions_failed"] == 4
    assert a["L_ratio"]["segment_over_pointwise_exact"]["median"] == pytest.approx(2.0)
    assert a["L_ratio"]["frac_segment_gt_pointwise_exact"] == 1.0
    assert a["L_ratio"]["pointwise_power_over_exact_min"] == pytest.approx(20.0)


def test_report_uses_e_plus_and_works_without_the_new_keys():
    rec = _record([0.94, 0.95, 1.0, 1.1], 1.0)
    rec["E_analytic_next"] = torch.full((1, 4), 2.0, dtype=F64)               # ignored: E_plus is there
    assert alignment_report(rec, alpha=1.0)["all_steps"]["lemma"]["decreased_when_held"] == 2
    del rec["E_plus"]                                                         # a record of the earlier kind
    rep = alignment_report(rec, alpha=1.0)
    assert rep["all_steps"]["lemma"]["decreased_when_held"] == 0
    assert "lemma_pointwise" not in rep["all_steps"] and "L_ratio" not in rep["all_steps"]


# --- the recorder on settle -------------------------------------------------------------------------
def test_recorder_on_a_quadratic_gives_the_restricted_eigenvalue_and_the_operator_next_energy():
    """Analytic E = 0.5 s^T A s, learned = 3 x the same energy: delta_cal = 0 (alpha = 1/3). L is the
    top |eigenvalue| of A on the free coordinates at every step; E(s+) is the operator's next energy
    bit for bit; eta = lr * 3 below 2/L, so every step qualifies and meets the guaranteed decrease."""
    gen = torch.Generator().manual_seed(6)
    D = 5
    A = _spd(gen, D, [4.0, 3.0, 2.0, 1.0, 0.5])
    pin = Pin(torch.tensor([True, False, False, False, False]), torch.zeros(D, dtype=F64))
    free = (~pin.mask).to(F64)
    L_free = float(np.abs(np.linalg.eigvalsh(A.numpy()[1:, 1:])).max())
    analytic, learned = Quadratic(A), Quadratic(3.0 * A)
    lr = 0.9 * 2 / L_free / 3
    rec = AlignmentRecorder(analytic, lambda s, c: torch.ones(s.shape[0], dtype=F64), free, lr)
    s0 = torch.randn(6, D, generator=gen, dtype=F64)
    out, _ = settle(s0, None, learned, steps=15, lr=lr, pin=pin, step_hook=rec, tol=0.0)
    r = rec.finish(out, None)
    torch.testing.assert_close(r["L"], torch.full((15, 6), L_free, dtype=F64), rtol=1e-12, atol=0)
    torch.testing.assert_close(r["L_start"], r["L"], rtol=1e-12, atol=0)
    assert torch.equal(r["E_plus"], r["E_analytic_next"])
    rep = alignment_report(r, tol=1e-9)
    assert rep["alpha"] == pytest.approx(1 / 3, rel=1e-12)
    lem = rep["all_steps"]["lemma"]
    assert rep["all_steps"]["n_states"] == 90 and rep["all_steps"]["excluded_fraction"] == 0
    assert lem["conditions_held"] == 90
    assert lem["guaranteed_decrease_when_held"] == 90 and lem["guarantee_shortfall_max"] <= 0
    # Above 2/L: no step qualifies, and the energy goes up along the top eigenvector.
    rec = AlignmentRecorder(analytic, lambda s, c: torch.ones(s.shape[0], dtype=F64), free, 1.2 * 2 / L_free / 3)
    out, _ = settle(s0, None, learned, steps=40, lr=1.2 * 2 / L_free / 3, pin=pin, step_hook=rec, tol=0.0)
    lem = alignment_report(rec.finish(out, None), tol=1e-9)["all_steps"]["lemma"]
    assert lem["conditions_held"] == 0 and lem["descent_when_failed"] < 1


def test_recorder_on_the_analytic_operator_meets_the_guarantee_wherever_it_applies():
    """Settle the paper's energy (barrier + anchor) with the recorder comparing it with itself
    (delta = 0): wherever the step condition holds with the segment constant, the decrease is at
    least eta (1 - L eta / 2) |g|^2, and the segment constant exceeds the pointwise one somewhere."""
    space, barrier, ctx, s, _, interior = _barrier_setup(n=10, seed=7)
    energy = EnergySum([barrier, ProposalAnchor(0.05)])
    ctx = ctx.with_anchor(s)
    pin = space.pin
    rec = AlignmentRecorder(energy, barrier, interior, 0.025)
    out, _ = settle(s, ctx, energy, steps=60, lr=0.025, clip=2.0, pin=pin, step_hook=rec)
    r = rec.finish(out, ctx)
    rep = alignment_report(r, alpha=1.0)
    act = rep["constraint_active"]
    assert act["delta_cal"]["median"] == pytest.approx(0.0, abs=1e-12)
    assert act["lemma"]["conditions_held"] > 0
    assert act["lemma"]["guaranteed_decrease_when_held"] == act["lemma"]["conditions_held"]
    assert (r["L"] >= r["L_start"]).all() and (r["L"] > 1.01 * r["L_start"]).any()
    assert act["lemma"]["conditions_held"] <= act["lemma_pointwise_exact"]["conditions_held"]


def test_recorder_computes_the_segment_constant_where_the_conditions_hold_with_the_pointwise_one():
    """L >= L_start, so only the states that qualify with L_start can qualify with L: by default the
    segment constant is computed there only. g~ = g (alpha = 1, delta = 0) on every row, and the
    step crosses a hinge (curvature 1 -> 31) on every row; rows 0 and 2 take eta = 1.5 < 2 / L_start,
    rows 1 and 3 a step 5 x longer (a clip factor of 5), which cannot qualify."""
    D = 3
    w = torch.tensor([1.0, 0.0, 0.0], dtype=F64)
    analytic = Quadratic(torch.eye(D, dtype=F64), [(30.0, w, 0.0)])                   # active for x > 0
    s0 = torch.tensor([[-0.05, 0.0, 0.0]] * 4, dtype=F64)
    g = s0.clone()                                             # the analytic gradient at s0 (hinge inactive)
    scale = torch.tensor([1.0, 5.0, 1.0, 5.0], dtype=F64)[:, None]
    lr = 1.5                                                   # x: -0.05 -> 0.025 (or 0.325): crosses 0
    one = lambda s, c: torch.ones(s.shape[0], dtype=F64)
    out = {}
    for mode in ("candidates", "all"):
        rec = AlignmentRecorder(analytic, one, torch.ones(D, dtype=F64), lr, segment=mode)
        rec(0, s0, g, scale * g, None)
        out[mode] = rec.finish(s0 - lr * scale * g, None)
    np.testing.assert_allclose(out["all"]["L_start"][0].numpy(), [1.0] * 4, rtol=1e-12)
    np.testing.assert_allclose(out["all"]["L"][0].numpy(), [31.0] * 4, rtol=1e-12)
    np.testing.assert_allclose(out["candidates"]["L"][0].numpy(), [31.0, 1.0, 31.0, 1.0], rtol=1e-12)
    assert out["candidates"]["L_segment_computed"][0].tolist() == [True, False, True, False]
    # Either way the counts agree: with L = 31 the bound is 2/31 < 1.5, nothing qualifies.
    for mode in out:
        lem = alignment_report(out[mode])["all_steps"]["lemma"]
        assert lem["conditions_held"] == 0 and lem["held_without_segment_L"] == 0
        assert alignment_report(out[mode])["all_steps"]["lemma_pointwise_exact"]["conditions_held"] == 2
    with pytest.raises(ValueError, match="segment"):
        AlignmentRecorder(analytic, one, torch.ones(D, dtype=F64), lr, segment="some")
