"""The Panda path energy against closed forms and a property the operator must give it:

- on the straight line from start to goal (the state 0), the smoothness term is |goal - start|^2 exactly (W - 1
  equal steps of (goal - start) / (W - 1), weighted by W - 1);
- the collision term is 0 exactly when every sphere of the free waypoints clears every primitive by the margin,
  the limit term is 0 inside the URDF's limits;
- the collision term and its gradient, from the pairs within the margin alone, equal those of every pair;
- the batched context slices like its rows, its features give back its primitives, and padding never touches
  the arm;
- settling with the line search lowers the energy at every step on the fixture problems.
"""
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("pytorch_kinematics")
from settling.errors import ConfigError  # noqa: E402
from settling.operator import settle  # noqa: E402
from settling.tasks.panda import problems as P  # noqa: E402
from settling.tasks.panda.energy import (PandaContext, PathEnergy, SphereVerdict, densify,  # noqa: E402
                                        primitives_from_features, time_steps)
from settling.tasks.panda.kinematics import SphereArm  # noqa: E402
from settling.tasks.panda.config import EnergyConfig, PandaConfig, VerdictConfig  # noqa: E402

FIX = Path(__file__).parent / "fixtures" / "panda"
LOWER = [-2.9671, -1.8326, -2.9671, -3.1416, -2.9671, -0.0873, -2.9671]     # the URDF's limits
UPPER = [2.9671, 1.8326, 2.9671, 0.0, 2.9671, 3.8223, 2.9671]


def fixture(family, index):
    return P.load_problem(FIX, family, index)


@pytest.fixture(scope="module")
def setup():
    arm = SphereArm(FIX / "panda_spherized.urdf")
    ctx = PandaContext.of([fixture("cage", 1), fixture("table_pick", 58)], waypoints=12)
    return arm, ctx


def test_terms_against_closed_forms(setup):
    arm, ctx = setup
    W = 12
    s = torch.zeros(2, (W - 2) * 7, dtype=torch.float64)
    smooth_only = PathEnergy(arm, LOWER, UPPER, collision=0.0, limits=0.0)
    assert torch.allclose(smooth_only(s, ctx), (ctx.goal - ctx.start).pow(2).sum(1), rtol=1e-12)
    energy = PathEnergy(arm, LOWER, UPPER, smooth=0.0, limits=0.0)
    clear = energy.clearance(ctx.path(s)[:, 1:-1], ctx)
    hit = energy(s, ctx)
    assert torch.equal(hit == 0, (clear >= energy.margin).flatten(1).all(1))
    assert (~ctx.real[0]).any() and torch.isinf(clear[0][..., ~ctx.real[0]]).all()   # row 0 is padded
    limits_only = PathEnergy(arm, LOWER, UPPER, collision=0.0, smooth=0.0)
    assert torch.all(limits_only(s, ctx) == 0)
    bent = ctx.path(s)[:, 1:-1].clone()
    bent[:, :, 3] = 0.5                                                      # joint 4 above its upper limit 0
    bent = ctx.state_of(torch.cat((ctx.start[:, None], bent, ctx.goal[:, None]), 1))
    assert torch.allclose(limits_only(bent, ctx), 100.0 * (W - 2) * torch.tensor([0.25, 0.25],
                          dtype=torch.float64))


def test_spacing_puts_the_smoothness_minimum_on_its_time_grid(setup):
    """sum |dq_i|^2 / dt_i with the ends fixed is least at dq_i = dt_i (goal - start), where it is |goal - start|^2
    (the dt sum to 1); with even steps it is more."""
    arm, ctx = setup
    W = 12
    energy = PathEnergy(arm, LOWER, UPPER, collision=0.0, limits=0.0, spacing=0.8)
    dt = time_steps(W, 0.8)
    assert torch.isclose(dt.sum(), torch.tensor(1.0, dtype=torch.float64)) and dt[0] < dt[W // 2] / 3
    t = torch.cat((torch.zeros(1, dtype=torch.float64), dt.cumsum(0)))
    q = ctx.start[:, None] + t[None, :, None] * (ctx.goal - ctx.start)[:, None]             # (2, W, 7) on the grid
    s = ctx.state_of(q).requires_grad_(True)
    e = energy(s, ctx)
    torch.testing.assert_close(e.detach(), (ctx.goal - ctx.start).pow(2).sum(1), rtol=1e-12, atol=0)
    (g,) = torch.autograd.grad(e.sum(), s)
    assert g.abs().max() < 1e-10                                                            # a stationary point
    even = torch.zeros_like(s)                                                              # the straight line
    assert bool((energy(even, ctx) > e.detach() * 1.05).all())
    with pytest.raises(ValueError, match="spacing"):
        PathEnergy(arm, LOWER, UPPER, spacing=1.0)
    with pytest.raises(ConfigError, match="spacing must be in"):                  # the config names the field
        EnergyConfig(spacing=1.0)


def test_goal_allowance_caps_each_pairs_margin_at_the_goals_own_clearance(setup):
    """Against every pair's closed form: margin_sp = min(margin, max(0, clearance of the pair at the goal)) for a
    hand or finger sphere on the last segment (the judge's rule), for every pair with goal_rule='path' (the rule
    before); the full margin elsewhere."""
    arm, ctx = setup
    gen = torch.Generator().manual_seed(3)
    s = 0.05 * torch.randn(2, 10 * 7, generator=gen, dtype=torch.float64)
    full = PathEnergy(arm, LOWER, UPPER, smooth=0.0, limits=0.0, margin=0.05)
    q = ctx.path(s)
    clear = full.clearance(q[:, 1:-1], ctx)                                     # (B, W - 2, S, P)
    at_goal = full.clearance(q[:, -1:], ctx)                                    # (B, 1, S, P)
    capped = at_goal.clamp(min=0, max=0.05)
    last = torch.zeros(clear.shape[1], dtype=torch.bool)
    last[-1] = True                                              # substeps 1: the last segment starts at q_{W-2}
    hand = arm.hand_spheres
    assert hand.any() and not hand.all()
    for rule, where in (("last_segment", last[:, None] & hand[None]), ("path", torch.ones_like(last[:, None] & hand))):
        allow = PathEnergy(arm, LOWER, UPPER, smooth=0.0, limits=0.0, margin=0.05, goal_allowance=True, goal_rule=rule)
        margin = torch.where(where[None, :, :, None], capped, torch.full_like(capped, 0.05))
        expected = ((margin - clear).clamp(min=0).pow(2) * torch.isfinite(clear)).nan_to_num().sum((1, 2, 3))
        assert torch.allclose(allow(s, ctx), allow.collision * expected, rtol=1e-9), rule
        assert torch.all(allow(s, ctx) <= full(s, ctx))
    assert (at_goal[0] < 0.05).any() and allow(s, ctx)[0] < full(s, ctx)[0]     # cage 1's grasp: the cap acts


def test_penetration_is_the_deepest_pair_beyond_the_goals_own_and_the_verdict_grades_it_and_the_limits(setup):
    """Against every pair's closed form: the deepest min(c, clearance at the goal) - clearance over the path's
    interior configurations (c = 0: the penetration; 0 where every sphere is clear by c); the verdict is feasible
    exactly where the penetration is 0 and every waypoint is inside the joint limits (else +inf), and of grade 0
    where the shortfall at its clearance is 0 too (else 1)."""
    arm, ctx = setup
    s = 0.3 * torch.randn(1, 10 * 7, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    s = torch.cat((torch.zeros(2, 70, dtype=torch.float64), s))                 # the straight lines, then a bend
    ctx3 = ctx[torch.tensor([0, 1, 1])]                                          # cage 1, table_pick 58 twice
    q = ctx3.path(s)
    inf = float("inf")
    for goal_allowance in (False, True):
        energy = PathEnergy(arm, LOWER, UPPER, margin=0.05, goal_allowance=goal_allowance)
        clear = energy.clearance(q[:, 1:-1], ctx3)                               # (B, W - 2, S, P)
        got = {}
        for c in (0.0, 0.02):
            allow = (energy.clearance(q[:, -1:], ctx3).clamp(max=c) if goal_allowance
                     else torch.full((1,), c, dtype=torch.float64))
            want = (allow - clear).clamp(min=0).nan_to_num().flatten(1).amax(1)
            got[c] = energy.penetration(s, ctx3, clearance=c) if c else energy.penetration(s, ctx3)
            assert torch.allclose(got[c], want, rtol=1e-9, atol=0)
        free = got[0.0] == 0
        assert bool(free.any()) and bool((~free).any())
        assert torch.equal(SphereVerdict(energy)(s, ctx3), torch.where(free, 0.0, inf).to(s))
        graded = SphereVerdict(energy, clearance=0.02)(s, ctx3)
        assert torch.equal(graded, torch.where(free, (got[0.02] > 0).to(s), inf))
        assert bool((graded == 1).any())                                         # the clearance acts
    bent = q.clone()
    bent[:, 1:-1, 3] = 0.5                                                       # joint 4 above its upper limit 0
    assert bool(torch.isinf(SphereVerdict(energy)(ctx3.state_of(bent), ctx3)).all())
    with pytest.raises(ValueError, match="clearance must be in"):
        SphereVerdict(energy, clearance=0.06)                                    # beyond the margin's pairs
    with pytest.raises(ConfigError, match="verdict.clearance must be <= energy.margin"):  # the config names it
        PandaConfig(verdict=VerdictConfig(clearance=0.06))


def test_near_pairs_give_the_energy_and_gradient_of_every_pair(setup):
    arm, ctx = setup
    energy = PathEnergy(arm, LOWER, UPPER, smooth=0.0, limits=0.0)
    g = torch.Generator().manual_seed(0)
    s = (0.3 * torch.randn(2, 10 * 7, generator=g, dtype=torch.float64)).requires_grad_(True)
    (grad,) = torch.autograd.grad(energy(s, ctx).sum(), s)
    s2 = s.detach().clone().requires_grad_(True)
    every = (energy.margin - energy.clearance(ctx.path(s2)[:, 1:-1], ctx)).clamp(min=0).pow(2).sum((1, 2, 3))
    (ref,) = torch.autograd.grad(100.0 * every.sum(), s2)
    assert float(every.detach().min()) > 0                                 # the paths touch something
    assert torch.allclose(energy(s, ctx), 100.0 * every, rtol=1e-10) and torch.allclose(grad, ref, rtol=1e-8, atol=1e-10)


def test_context_slices_like_its_rows_and_its_features_give_back_its_primitives(setup):
    _, ctx = setup
    one = ctx[1:2]
    assert one.seeds.tolist() == [1] and torch.equal(one.start, ctx.start[1:2]) and torch.equal(one.real, ctx.real[1:2])
    picked = ctx[torch.tensor([1, 0])]
    assert picked.seeds.tolist() == [1, 0] and torch.equal(picked.goal[0], ctx.goal[1])
    back = primitives_from_features(ctx.features())
    real = ctx.real
    assert torch.equal(back["real"], real) and torch.equal(back["is_box"][real], ctx.is_box[real])
    for k in ("position", "half", "rotation"):
        assert torch.allclose(back[k][real], getattr(ctx, k)[real], atol=1e-12)


def test_line_search_settling_lowers_the_energy_every_step(setup):
    arm, ctx = setup
    energy = PathEnergy(arm, LOWER, UPPER)
    _, st = settle(torch.zeros(2, 10 * 7, dtype=torch.float64), ctx, energy, steps=15, lr=1e-3, line_search=True)
    assert torch.all(torch.diff(st.energy, dim=1) <= 0) and torch.all(st.energy[:, -1] < st.energy[:, 0])


def test_densify_is_the_judges_even_interpolation():
    from settling.tasks.panda.judge import interpolate
    g = torch.Generator().manual_seed(1)
    q = torch.randn(3, 5, 7, generator=g, dtype=torch.float64)
    assert torch.equal(densify(q, 1)[0], q)
    d, w = densify(q, 4)
    assert d.shape == (3, 4 * 4 + 1, 7) and torch.equal(d[:, ::4], q) and torch.equal(w[:-1], torch.full((16,), 0.25,
                                                                                                    dtype=w.dtype))
    # one segment whose largest joint step is exactly 4 resolutions: the judge inserts the same 3 configurations
    w = torch.zeros(2, 7, dtype=torch.float64)
    w[1, 2], w[1, 5] = 0.08, -0.04
    assert np.allclose(interpolate(w.numpy(), 0.02), densify(w[None], 4)[0][0].numpy(), atol=1e-15)


def test_densify_cuts_the_end_segments_finer_and_weighs_every_segment_alike():
    from settling.tasks.panda.judge import interpolate
    q = torch.randn(2, 6, 7, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    d, w = densify(q, 4, ends=8)
    assert d.shape == (2, 8 + 3 * 4 + 8 + 1, 7) and w.shape == (d.shape[1],)
    first, middle, last = d[:, :8], d[:, 8:20], d[:, 20:]
    assert torch.equal(first[:, 0], q[:, 0]) and torch.equal(middle[:, ::4], q[:, 1:4]) and torch.equal(last[:, 0], q[:, 4])
    assert torch.equal(last[:, -1], q[:, -1])
    # each end segment at 8 even configurations: the judge's interpolation of that segment at 1/8 of its step
    for seg, got in ((0, first), (4, torch.cat((last, ), 1))):
        a, b = q[0, seg].numpy(), q[0, seg + 1].numpy()
        res = np.abs(b - a).max() / 8
        want = interpolate(np.stack((a, b)), res * (1 + 1e-9))
        assert np.allclose(want[:8], got[0, :8].numpy(), atol=1e-12)
    # every segment weighs 1: the weights of its configurations (the goal's last, 1, is never summed)
    sums = torch.stack((w[:8].sum(), w[8:12].sum(), w[12:16].sum(), w[16:20].sum(), w[20:28].sum()))
    assert torch.allclose(sums, torch.ones(5, dtype=w.dtype))
    assert torch.equal(densify(q, 4, ends=4)[0], densify(q, 4)[0])


def test_substeps_see_a_segment_through_an_obstacle_that_its_waypoints_miss(setup):
    arm, _ = setup
    home = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
    q = torch.tensor([home] * 5, dtype=torch.float64)
    q[:, 0] = torch.tensor([-1.2, -0.6, 0.0, 0.6, 1.2], dtype=torch.float64)      # a base sweep in 0.6 rad steps
    hand = arm.centres(q[None, 2:3])[0, 0].mean(0)
    # a thin post where the arm is halfway between waypoints 2 and 3 (base angle 0.3): turn the hand's centre by 0.3
    c, s_ = np.cos(0.3), np.sin(0.3)
    x, y, z = hand.tolist()
    post = P.Primitive("post", "box", (0.02, 0.02, 0.2), (c * x - s_ * y, s_ * x + c * y, z), (0.0, 0.0, 0.0, 1.0))
    prob = P.Problem("box", 1, (post,), tuple(q[0].tolist()), tuple(q[-1].tolist()))
    ctx = PandaContext.of([prob], waypoints=5)
    s = ctx.state_of(q[None])
    coarse = PathEnergy(arm, LOWER, UPPER, margin=0.005, smooth=0.0, limits=0.0)
    fine = PathEnergy(arm, LOWER, UPPER, margin=0.005, smooth=0.0, limits=0.0, substeps=4)
    assert float(coarse.clearance(q[None, 1:-1], ctx).min()) > 0.005         # every waypoint clears the post
    assert float(coarse(s, ctx)) == 0.0 and float(fine(s, ctx)) > 0.0


def test_ends_see_a_last_segment_through_an_obstacle_that_substeps_miss(setup):
    """A small box where the arm's outermost sphere (a fingertip) is at 7/8 of the last segment: 4 substeps check
    0, 1/4, 1/2, 3/4 of it and miss it; 8 configurations in the end segments find it, weighted 1/8 (the energy is
    then the hinge at that one configuration, / 8)."""
    arm, _ = setup
    reach = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, -0.785)                      # the fingers open along the radius
    q = torch.tensor([reach] * 5, dtype=torch.float64)
    q[:, 0] = torch.tensor([-2.4, -1.2, 0.0, 1.2, 2.4], dtype=torch.float64)      # a base sweep in 1.2 rad steps
    centres = arm.centres(q[None, 2:3])[0, 0]
    x, y, z = centres[int(centres[:, :2].norm(dim=1).argmax())].tolist()         # the sphere farthest from the axis
    c, s_ = np.cos(2.25), np.sin(2.25)                                            # base angle 1.2 + 7/8 1.2
    post = P.Primitive("post", "box", (0.005, 0.005, 0.005), (c * x - s_ * y, s_ * x + c * y, z), (0.0, 0.0, 0.0, 1.0))
    prob = P.Problem("box", 1, (post,), tuple(q[0].tolist()), tuple(q[-1].tolist()))
    ctx = PandaContext.of([prob], waypoints=5)
    s = ctx.state_of(q[None])
    kw = dict(margin=0.005, smooth=0.0, limits=0.0, substeps=4)
    plain, ends = PathEnergy(arm, LOWER, UPPER, **kw), PathEnergy(arm, LOWER, UPPER, **kw, ends=8)
    assert float(plain(s, ctx)) == 0.0 and float(ends(s, ctx)) > 0.0
    at = q[3:4].clone()
    at[0, 0] = 2.25
    one = (0.005 - plain.clearance(at[None], ctx)).clamp(min=0).pow(2).sum()
    assert float(one) > 0 and float(ends(s, ctx)) == pytest.approx(100.0 * float(one) / 8, rel=1e-9)


@pytest.mark.parametrize("substeps,ends", [(1, 0), (3, 5)])
def test_max_term_is_the_worst_weighted_hinge_of_every_pair(setup, substeps, ends):
    """Against the all-pairs clearance (another code path): collision x the largest weight x relu(margin - d)^2
    over every (configuration, sphere, primitive) the collision term reads, 0 where every pair clears the margin;
    and never above the collision term it is a term of."""
    arm, ctx = setup
    energy = PathEnergy(arm, LOWER, UPPER, margin=0.05, collision=1000.0, substeps=substeps, ends=ends)
    rep = ctx[torch.arange(2).repeat(4)]
    s = 0.3 * torch.randn(len(rep), 10 * 7, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    s[:2] = 0.0                                                                  # the straight lines too
    dense, weight = densify(rep.path(s), substeps, ends)
    d = energy.clearance(dense[:, 1:-1], rep)                                   # (B, W', S, P)
    hinge = (energy.margin - d).clamp(min=0).pow(2) * weight[1:-1, None, None]
    want = energy.collision * hinge.flatten(1).amax(1)
    got = energy.max_term(s, rep)
    assert bool((want > 0).all()) and bool((want < want.max()).any())
    assert torch.allclose(got, want, rtol=1e-9, atol=1e-12)
    assert bool((got <= energy.part_energy(s, rep, "constraint") * (1 + 1e-12)).all())
    away = dataclasses.replace(rep, position=rep.position + 100.0)              # every primitive 100 m off
    assert bool((energy.max_term(s, away) == 0).all())
