"""Models that read the obstacles as a set, the compositional critic, respaced DDPM sampling and
multi-start Settling: the properties each must have by construction."""
import pytest
import torch

from settling.energies.analytic import Tension
from settling.energies.base import EnergySum
from settling.errors import ConfigError, Unsupported
from settling.methods.multistart import MultiStartSettling, grades, pick_start
from settling.methods.settling import Settling
from settling.models.base import FlatEncoder, SetEncoder
from settling.models.critic import CompositionalCritic
from settling.models.ddpm import DDPM
from settling.models.mdn import MDN
from settling.operator import OperatorConfig
from settling.tasks.slalom.core import make_slalom_contexts, task_space
from settling.tasks.slalom.planner import EnergyConfig, analytic_energy
from settling.tasks.slalom.task import SlalomConfig, SlalomTask

T = SlalomConfig()
# What every learned model of the task is built with: its state space (15 spline knots, 64 waypoints,
# start and goal pinned) and its features (4 per obstacle slot, 6 slots: the largest training K).
KW = SlalomTask(T).model_kwargs()
assert KW["features"]["dim"] == 24


def _shuffled_and_padded(ctx, perm, pad):
    """The same contexts with the obstacle slots permuted and ``pad`` padding slots appended."""
    f = ctx.features().reshape(len(ctx), -1, 4)[:, perm]
    return torch.cat((f, torch.zeros(len(ctx), pad, 4, dtype=f.dtype)), 1).flatten(1)


def test_set_encoder_ignores_order_and_padding():
    torch.manual_seed(0)
    enc = SetEncoder(width=16).eval()
    ctx = make_slalom_contexts(range(4), 5, T)
    a = enc(ctx.features().float())
    b = enc(_shuffled_and_padded(ctx, torch.tensor([3, 0, 4, 1, 2]), 3).float())
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_flat_encoder_pads_fewer_slots_and_refuses_more_obstacles():
    enc = FlatEncoder(4 * 6, token_dim=4)
    few = make_slalom_contexts(range(3), 2, T).features()
    assert torch.equal(enc(few)[:, :8], few) and (enc(few)[:, 8:] == 0).all()
    with pytest.raises(Unsupported, match="6 obstacle slots"):
        enc(make_slalom_contexts(range(3), 8, T).features())


def test_compositional_critic_is_a_sum_over_obstacles_in_any_order():
    """E(s, c) - psi(s) is the sum of one-obstacle energies; order and padding do not matter; any K works."""
    torch.manual_seed(0)
    critic = CompositionalCritic(**KW, hidden=16).double()
    for k in (3, 10):
        ctx = make_slalom_contexts(range(3), k, T)
        s = torch.randn(3, T.n_knots, dtype=torch.float64) * 0.1
        full = critic(s, ctx)
        wp = critic.space.decode(s)
        f = ctx.features().reshape(3, -1, 4)
        singles = sum(critic.obstacle_energy(wp, f[:, j].double()) for j in range(k))
        torch.testing.assert_close(full, singles + critic.quality(wp))
        perm = torch.randperm(k)
        torch.testing.assert_close(full, critic(s, _shuffled_and_padded(ctx, perm, 2)))


def test_compositional_critic_gradient_matches_central_differences(central_differences):
    torch.manual_seed(1)
    critic = CompositionalCritic(**KW, hidden=16).double()
    ctx = make_slalom_contexts([5], 4, T)
    s = 0.1 * torch.randn(1, T.n_knots, dtype=torch.float64)
    _, g = critic.energy_and_grad(s, ctx)
    torch.testing.assert_close(g, central_differences(lambda x: critic(x, ctx), s), rtol=1e-5, atol=1e-7)


def test_the_critics_max_term_is_its_constant_potential_exactly_where_a_waypoint_is_inside_an_obstacle():
    """With phi = c everywhere, the largest pair term is c * the largest window weight: c exactly when some
    waypoint is inside or on an obstacle (the window is 1 there and below 1 outside), by the geometry alone."""
    torch.manual_seed(2)
    critic = CompositionalCritic(**KW, hidden=16).double()
    with torch.no_grad():
        critic.phi[-1].weight.zero_()
        critic.phi[-1].bias.fill_(0.3)
    ctx = make_slalom_contexts(range(40), 2, T)
    s = torch.randn(40, T.n_knots, dtype=torch.float64) * 0.5
    wp = critic.space.decode(s)
    o = ctx.features().reshape(40, -1, 4).double()
    gap = (wp[:, None] - o[:, :, None, :2]).norm(dim=-1) - o[:, :, None, 2]       # (B, K, N) edge distances
    inside = (gap <= 0).flatten(1).any(1)
    term = critic.max_term(s, ctx)
    assert 0 < int(inside.sum()) < 40                                       # both kinds of path are tested
    torch.testing.assert_close(term[inside], torch.full_like(term[inside], 0.3))
    assert bool((term[~inside] < 0.3).all()) and bool((term >= 0).all())
    with torch.no_grad():                                                   # a sum of its terms, as before
        torch.testing.assert_close(critic.part_energy(s, ctx, "constraint"),
                                   critic.pair_terms(wp, ctx.features().double()).flatten(1).sum(1))


def test_the_starts_rank_by_the_select_scores_in_turn_then_by_draw_order():
    inf = float("inf")
    energy = torch.tensor([[3.0, 2.0, 1.0], [3.0, 2.0, 1.0], [1.0, inf, 3.0], [inf, inf, inf]])
    worst = torch.tensor([[0.0, 0.0, 5.0], [1.0, 0.0, 0.5], [2.0, -1.0, 2.0], [0.0, 0.0, 0.0]])
    # row 0: two starts tie on the worst term, the lower energy (1) or the first drawn (0) wins; row 1: one
    # start has the lowest worst term; row 2: the diverged start never wins, a tie falls to the energy or the
    # draw order; row 3: all diverged, the first
    assert pick_start(energy, None, [worst]).tolist() == [0, 1, 0, 0]
    assert pick_start(energy, None, [worst, energy]).tolist() == [1, 1, 0, 0]
    assert pick_start(energy).tolist() == pick_start(energy, None, [energy]).tolist() == [2, 2, 0, 0]
    grade = torch.tensor([[inf, inf, 0.0], [0.0, inf, 0.0], [inf, inf, inf], [0.0, 0.0, 0.0]])
    assert pick_start(energy, grade, [worst]).tolist() == [2, 2, 0, 0]     # the verdict still ranks first


def test_a_multistart_selects_by_the_critics_worst_term_when_asked_and_refuses_an_energy_without_one():
    method, analytic = _multistart(4, steps=10)
    torch.manual_seed(3)
    critic = CompositionalCritic(**KW, hidden=16).double()
    ctx = make_slalom_contexts(range(6), 4, T)
    runs = {tuple(sel): MultiStartSettling(method.space, method.sampler, critic, method.cfg, starts=4, select=sel)(
        ctx, torch.Generator().manual_seed(0)) for sel in (["energy"], ["max_term"], ["max_term", "energy"])}
    scores = runs[("energy",)].info["scores"]
    assert set(scores) == {"energy", "max_term"}
    for sel, out in runs.items():
        assert torch.equal(out.info["scores"]["max_term"], scores["max_term"])   # the same settled starts
        assert torch.equal(out.info["picked"], pick_start(scores["energy"], None, [scores[n] for n in sel]))
    torch.testing.assert_close(critic.max_term(runs[("max_term",)].info["state"], ctx),
                               scores["max_term"].min(1).values)
    worst = MultiStartSettling(method.space, method.sampler, critic, method.cfg, starts=4, select=["max_term"])
    out = runs[("max_term",)]
    rep = ctx[torch.arange(6).repeat_interleave(4)]
    assert torch.equal(worst.pick(out.info["settled"]["state"], rep, out.info["energy"].flatten()), out.info["picked"])
    from settling.experiments.phases import success_along_run         # the steps sweep picks by the same rule
    task = SlalomTask(T)
    sweep = success_along_run(task, worst, ctx, torch.Generator().manual_seed(0), [4])
    assert sweep[0]["success"] == float(task.score(worst.variant(steps=4)(ctx, torch.Generator().manual_seed(0)),
                                                   ctx)["valid"].double().mean())
    from settling.experiments.analysis import by_select
    valid = torch.rand(6, 4, generator=torch.Generator().manual_seed(1)) > 0.5
    rows = torch.arange(6)
    assert by_select(runs[("energy",)].info, valid) == {
        ",".join(sel): float(valid[rows, out.info["picked"]].double().mean()) for sel, out in runs.items()}
    tension = EnergySum([Tension(method.space, 1.0)])                   # no term of terms: no max_term
    assert set(MultiStartSettling(method.space, method.sampler, tension, method.cfg, starts=4)(
        ctx, torch.Generator().manual_seed(0)).info["scores"]) == {"energy"}
    for bad, match in ((["max_term"], "max_term needs a constraint that is a sum"), ("energy", "non-empty list"),
                       ([], "non-empty list"), (["lowest"], "non-empty list")):
        with pytest.raises(ConfigError, match=match):
            MultiStartSettling(method.space, method.sampler, tension, method.cfg, starts=4, select=bad)


def test_the_analytic_energys_max_term_is_its_deepest_single_barrier_term():
    """The slalom energy's max_term: the barrier's largest weight * relu(radius + margin - d)^2 over waypoints and
    obstacles, from the geometry; 0 for a path that keeps the margin from every obstacle."""
    space = task_space(T)
    cfg = EnergyConfig()
    energy = analytic_energy(space, cfg)
    torch.manual_seed(0)
    ctx = make_slalom_contexts(range(30), 2, T)
    s = torch.randn(30, T.n_knots, dtype=torch.float64)
    wp = space.decode(s)
    d = ((wp[:, None] - ctx.centres[:, :, None]).pow(2).sum(-1) + 1e-8).sqrt()     # the barrier's d (its eps 1e-8)
    gap = d - (ctx.radii + cfg.margin)[..., None]                                   # (B, K, N)
    want = cfg.lam_obs * (-gap).clamp(min=0).pow(2).flatten(1).amax(1)
    torch.testing.assert_close(energy.max_term(s, ctx), want)
    assert bool((want == 0).any()) and bool((want > 0).any())


def test_ddpm_respacing_at_every_step_is_the_full_sampler():
    torch.manual_seed(0)
    model = DDPM(**KW, diffusion_steps=20, hidden=32, depth=2, encoder="set", encoder_width=16).eval()
    ctx = make_slalom_contexts(range(3), 4, T)
    full, n_full = model.sample(ctx, torch.Generator().manual_seed(3))
    again, n_again = model.sample(ctx, torch.Generator().manual_seed(3), steps=20)
    few, n_few = model.sample(ctx, torch.Generator().manual_seed(3), steps=5)
    assert torch.equal(full, again) and (n_full, n_again, n_few) == (20, 20, 5)
    assert model.timesteps(5) == [20, 15, 10, 6, 1]
    with pytest.raises(ValueError, match="1..20"):
        model.sample(ctx, torch.Generator(), steps=40)


def _multistart(starts, steps=40):
    torch.manual_seed(0)
    mdn = MDN(**KW, components=4, hidden=32, depth=2, encoder="set", encoder_width=16).eval()
    space = task_space(T)
    energy = analytic_energy(space, EnergyConfig())
    cfg = OperatorConfig(steps=steps, lr=0.004, sigma=0.0, clip=5.0, lam_anchor=0.0,
                         tie_break="generator")
    return MultiStartSettling(space, mdn, energy, cfg, starts=starts), energy


def test_multistart_keeps_the_lowest_final_energy_of_its_starts():
    method, energy = _multistart(4)
    ctx = make_slalom_contexts(range(5), 3, T)
    out = method(ctx, torch.Generator().manual_seed(0))
    e = out.info["energy"]                                                         # (B, starts)
    assert torch.equal(out.info["picked"], e.argmin(1))
    torch.testing.assert_close(energy(out.info["state"], ctx), e.min(1).values)
    assert out.paths.shape == (5, T.n_waypoints, 2) and out.info["all_paths"].shape == (5, 4, T.n_waypoints, 2)
    # cost: starts x (one MDN draw + 0 steps on an analytic energy + 0); gradients: starts x steps
    assert out.net_evals == 4 * 1 and out.grad_evals == 4 * 40


def test_a_verdict_picks_the_lowest_energy_among_the_starts_it_calls_feasible():
    method, energy = _multistart(4)
    ctx = make_slalom_contexts(range(5), 3, T)
    plain = method(ctx, torch.Generator().manual_seed(0))
    e = plain.info["energy"]                                                     # (B, starts)
    worst = e.argmax(1)
    # a verdict that calls only each context's highest-energy start feasible (and none in context 0)

    def verdict(states, contexts):
        free = torch.zeros(e.shape, dtype=torch.bool)
        free[torch.arange(5), worst] = True
        free[0] = False
        return free.reshape(-1)

    judged = MultiStartSettling(method.space, method.sampler, energy, method.cfg, starts=4, verdict=verdict)
    out = judged(ctx, torch.Generator().manual_seed(0))
    assert torch.equal(out.info["energy"], e) and bool((worst != e.argmin(1))[1:].all())  # the same settled starts
    assert torch.equal(out.info["picked"][1:], worst[1:]) and int(out.info["picked"][0]) == int(e[0].argmin())
    settled = plain.info["settled"]["state"].reshape(5, 4, -1)
    assert torch.equal(out.info["state"][1:], settled[torch.arange(1, 5), worst[1:]])
    with pytest.raises(ConfigError, match="verdict must name a callable"):
        MultiStartSettling(method.space, method.sampler, energy, method.cfg, starts=4, verdict="sphere_model")


def test_rounds_draw_more_starts_only_where_the_verdict_calls_none_feasible():
    method, energy = _multistart(4)
    ctx = make_slalom_contexts(range(5), 3, T)
    plain = method(ctx, torch.Generator().manual_seed(0))
    calls = []

    def verdict(states, contexts):       # context 0: no start feasible in round 1, all of them in round 2
        calls.append(contexts.seeds.tolist())
        return (contexts.seeds != 0) | (len(calls) > 1)

    rounds = MultiStartSettling(method.space, method.sampler, energy, method.cfg, starts=4, rounds=3, verdict=verdict)
    out = rounds(ctx, torch.Generator().manual_seed(0))
    ran = out.info["ran"]
    assert ran.shape == (5, 12) and ran[0, :8].all() and not ran[0, 8:].any() and not ran[1:, 4:].any()
    assert calls[1] == [0] * 4 and len(calls) == 2                  # round 2: context 0 alone; then it stops
    torch.testing.assert_close(out.info["energy"][:, :4], plain.info["energy"])  # round 1: the one-round draws
    assert torch.isinf(out.info["energy"][~ran]).all() and out.info["all_diverged"][~ran].all()
    assert int(out.info["picked"][0]) >= 4                            # the round-2 start its verdict called free
    torch.testing.assert_close(out.info["energy"][0, 4:8].min(), out.info["energy"][0, out.info["picked"][0]])
    assert torch.equal(out.paths[1:], plain.paths[1:])
    # cost: the mean starts settled (8 + 4 x 4) / 5 per context x (one MDN draw); gradients x 40 steps
    assert out.net_evals == pytest.approx(24 / 5) and out.grad_evals == pytest.approx(24 / 5 * 40)
    with pytest.raises(ConfigError, match="rounds=2 needs a verdict"):
        MultiStartSettling(method.space, method.sampler, energy, method.cfg, starts=4, rounds=2)


def test_a_graded_verdict_picks_the_lowest_energy_of_the_best_grade_and_rounds_go_on_until_grade_zero():
    inf = float("inf")
    energy = torch.tensor([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [1.0, inf, 3.0], [3.0, 2.0, 1.0]])
    grade = torch.tensor([[1.0, 0.0, 0.0], [1.0, inf, 1.0], [inf, 0.0, inf], [inf, inf, inf]])
    # row 0: the grade-0 start of lowest energy; row 1: grade 1, the lower energy; row 2: the grade-0 start
    # diverged, none feasible: the lowest of all; row 3: none feasible, the lowest of all
    assert pick_start(energy, grade).tolist() == [1, 0, 0, 2]
    assert torch.equal(pick_start(energy, torch.isfinite(grade)), pick_start(energy, grades(torch.isfinite(grade))))
    with pytest.raises(ConfigError, match="bools or float grades"):
        pick_start(energy, grade.long())
    method, energy_fn = _multistart(4)
    ctx = make_slalom_contexts(range(3), 3, T)
    calls = []

    def verdict(states, contexts):       # round 1: context 0 grade 1 only, the others 0; round 2: all grade 0
        calls.append(contexts.seeds.tolist())
        return torch.where((contexts.seeds == 0) & (len(calls) == 1), 1.0, 0.0)

    rounds = MultiStartSettling(method.space, method.sampler, energy_fn, method.cfg, starts=4, rounds=3,
                                verdict=verdict)
    out = rounds(ctx, torch.Generator().manual_seed(0))
    assert calls[1] == [0] * 4 and len(calls) == 2                  # a feasible start of grade 1 draws more
    assert 4 <= int(out.info["picked"][0]) < 8                        # and the grade-0 start of round 2 is kept


def test_an_mdn_sample_at_temperature_zero_is_its_components_mean_and_at_one_its_sample():
    torch.manual_seed(0)
    mdn = MDN(**KW, components=4, hidden=32, depth=2, encoder="set", encoder_width=16).eval()
    ctx = make_slalom_contexts(range(6), 3, T)
    plain, _ = mdn.sample(ctx, torch.Generator().manual_seed(1))
    one, _ = mdn.sample(ctx, torch.Generator().manual_seed(1), temperature=1.0)
    zero, _ = mdn.sample(ctx, torch.Generator().manual_seed(1), temperature=0.0)
    assert torch.equal(plain, one)
    with torch.no_grad():
        log_pi, mu, _ = mdn.params(mdn.feats(ctx))
    j = torch.multinomial(log_pi.exp(), 1, generator=torch.Generator().manual_seed(1)).squeeze(1)  # the same draw
    torch.testing.assert_close(zero, mdn.full_state(mu[torch.arange(6), j]))
    method, energy = _multistart(2)
    cool = MultiStartSettling(method.space, mdn, energy, method.cfg, starts=2, sample_temperature=0.0)
    assert cool.variant(steps=3).sample_temperature == 0.0
    ddpm = DDPM(**KW, diffusion_steps=5, hidden=16, depth=1, encoder="set", encoder_width=8)
    with pytest.raises(ConfigError, match="sample_temperature"):
        MultiStartSettling(method.space, ddpm, energy, method.cfg, starts=2, sample_temperature=0.5)


class Ordered:
    """A sampler that draws its ``index``-th state: every coordinate of draw i is 0.001 i (no network)."""

    def __init__(self, dim):
        self.dim, self.calls = dim, []

    def sample(self, context, generator=None, index=None):
        self.calls.append(index.tolist())
        return 0.001 * index.to(torch.float64)[:, None].expand(len(context), self.dim).clone(), 0


def test_a_list_of_samplers_draws_its_starts_from_each_in_turn_and_an_ordered_one_its_next_in_each_round():
    method, energy = _multistart(2, steps=0)                      # no steps: the starts are what is kept
    ordered = Ordered(method.space.dim)
    ctx = make_slalom_contexts(range(3), 3, T)
    calls = []

    def verdict(states, contexts):                                 # round 1: none feasible; round 2: all
        calls.append(len(contexts))
        return torch.full((len(contexts),), len(calls) > 1)

    both = MultiStartSettling(method.space, [method.sampler, ordered], energy, method.cfg, starts=2, rounds=3,
                              verdict=verdict)
    out = both(ctx, torch.Generator().manual_seed(0))
    assert out.info["ran"].shape == (3, 12) and out.info["ran"][:, :8].all() and not out.info["ran"][:, 8:].any()
    assert ordered.calls == [[0, 1] * 3, [2, 3] * 3]               # per context its next two, round by round
    start = out.info["start"]
    alone, _ = method.sampler.sample(ctx[torch.arange(3).repeat_interleave(2)], torch.Generator().manual_seed(0))
    first = both.draw(ctx, torch.Generator().manual_seed(0))[0].reshape(3, 4, -1)
    torch.testing.assert_close(first[:, :2].flatten(0, 1), alone.to(first.dtype))   # the MDN's draws first
    assert torch.equal(first[:, 2:, 0], torch.tensor([[0.0, 0.001]] * 3, dtype=first.dtype))
    assert start.shape == (3, method.space.dim)
    assert out.net_evals == pytest.approx(8 * 0.5)                 # 8 starts, half of them one MDN draw each
    with pytest.raises(ConfigError, match="a list of them"):
        MultiStartSettling(method.space, [method.sampler, object()], energy, method.cfg, starts=2)
    with pytest.raises(ConfigError, match="no sampler's sample"):
        MultiStartSettling(method.space, [ordered], energy, method.cfg, starts=2, sample_steps=5)


def test_one_start_is_settling_from_one_sample():
    method, energy = _multistart(1)
    ctx = make_slalom_contexts(range(5), 3, T)
    out = method(ctx, torch.Generator().manual_seed(2))
    s0, _ = method.sampler.sample(ctx, torch.Generator().manual_seed(2))
    ref = Settling(method.space, method.sampler, energy, method.cfg).relax(s0, ctx, torch.Generator())
    torch.testing.assert_close(out.paths, ref.paths)


def test_harness_reports_a_flat_model_beyond_its_slots_as_na_with_the_reason():
    from settling.harness import run_methods
    from settling.methods.samplers import ProposalOnly
    from settling.models.proposal import MLPProposal
    task = SlalomTask(T)
    torch.manual_seed(0)
    flat = ProposalOnly(task.space, MLPProposal(**task.model_kwargs(), hidden=8, depth=1).eval())
    sets = ProposalOnly(task.space, MLPProposal(**task.model_kwargs(), hidden=8, depth=1, encoder="set",
                                                encoder_width=8).eval())
    ctx = make_slalom_contexts(range(3), 8, T)
    rows, raw = run_methods(task, {"flat": flat, "set": sets}, ctx)
    assert "6 obstacle slots" in rows["flat"]["n/a"] and "flat" not in raw
    assert rows["set"]["n"] == 3 and "n/a" not in rows["set"]


def test_the_failure_split_is_disjoint_and_sums_to_the_failures():
    from settling.experiments.analysis import failure_split
    F, T_ = False, True
    # per context: (before, after, picked) -> its part
    before = torch.tensor([[F, F], [T_, F], [F, F], [T_, T_], [F, T_]])
    after = torch.tensor([[F, F], [F, F], [F, T_], [T_, F], [F, T_]])
    picked = torch.tensor([F, F, F, F, T_])
    f = failure_split(before, after, picked)
    assert (f["failed"], f["no_start"], f["settling_broke"], f["selection"]) == (4, 1, 1, 2)
    assert f["starts_any_before"] == pytest.approx(3 / 5) and f["starts_any_after"] == pytest.approx(3 / 5)


def test_the_selection_detail_reads_only_the_contexts_lost_to_selection():
    from settling.experiments.analysis import selection_detail
    F, T_ = False, True
    valid = torch.tensor([[F, T_, T_], [F, F, F], [T_, F, F], [F, T_, F]])
    energy = torch.tensor([[-3.0, -1.0, -2.5], [-1.0, -2.0, -3.0], [-1.0, -2.0, -0.5], [0.0, 1.0, 2.0]])
    pick = energy.argmin(1)                            # 0, 2, 1, 0: contexts 0, 2 and 3 lost to selection, 1 has no valid start
    length = torch.tensor([[1.3, 1.0, 1.0], [1.0, 1.0, 1.0], [1.0, 1.1, 1.0], [1.2, 1.0, 1.0]])
    d = selection_detail(energy.double(), valid, pick, {"length_ratio": length})
    assert d["contexts"] == 3
    # best valid minus picked: -2.5 - -3.0, -1.0 - -2.0, 1.0 - 0.0
    assert (d["energy_gap"]["p0"], d["energy_gap"]["p50"], d["energy_gap"]["p100"]) == pytest.approx((0.5, 1.0, 1.0))
    assert (d["picked_length_ratio"]["p0"], d["picked_length_ratio"]["p100"]) == pytest.approx((1.1, 1.3))
    assert selection_detail(energy.double(), valid, torch.tensor([1, 0, 0, 1]), {}) == {"contexts": 0}


def test_the_multistart_diagnostics_split_the_rows_own_failures():
    from settling.experiments.analysis import multistart_diagnostics
    method, _ = _multistart(4, steps=30)
    task = SlalomTask(T)
    ctx = make_slalom_contexts(range(24), 4, T)
    out = method(ctx, torch.Generator().manual_seed(0))
    starts = method.space.decode(out.info["all_starts"].flatten(0, 1)).reshape(out.info["all_paths"].shape)
    rows = torch.arange(len(ctx))
    torch.testing.assert_close(method.space.decode(out.info["start"]), starts[rows, out.info["picked"]])
    unsettled = method.variant(steps=0)(ctx, torch.Generator().manual_seed(0))   # no step: starts are the paths
    torch.testing.assert_close(method.space.decode(unsettled.info["all_starts"].flatten(0, 1)),
                               unsettled.info["all_paths"].flatten(0, 1))
    d = multistart_diagnostics(task, {"info": out.info}, ctx)
    f = d["failures"]
    returned_valid = task.score(out, ctx)["valid"]
    assert f["n"] == len(ctx) and f["failed"] == int((~returned_valid).sum())
    assert f["no_start"] + f["settling_broke"] + f["selection"] == f["failed"]
    assert f["starts_any_after"] == pytest.approx(d["oracle_success"])


def test_the_denoising_term_on_one_obstacle_keeps_one_real_obstacle_per_positive():
    torch.manual_seed(0)
    critic = CompositionalCritic(**KW, hidden=16, depth=2, quality_hidden=16, dsm_weight=1.0, dsm_obstacles="one")
    ctx = make_slalom_contexts(range(12), 3, T)
    f = torch.cat((ctx.features().float(), torch.zeros(len(ctx), 8)), 1)         # 3 obstacles + 2 padding slots
    thin = critic.denoising_features(f, torch.Generator().manual_seed(1)).reshape(len(ctx), -1, 4)
    o = f.reshape(len(ctx), -1, 4)
    assert torch.equal(thin[..., :3], o[..., :3])                                  # only the masks change
    assert torch.equal((thin[..., 3] > 0).sum(1), torch.ones(len(ctx), dtype=torch.long))
    assert not bool((thin[:, 3:, 3] > 0).any())                                    # never a padding slot
    assert len({int(i) for i in thin[..., 3].argmax(1)}) > 1                        # drawn, not always the first
    # with one obstacle in the context, 'one' and 'all' are the same loss
    single = make_slalom_contexts(range(6), 1, T)
    allc = CompositionalCritic(**KW, hidden=16, depth=2, quality_hidden=16, dsm_weight=1.0)
    allc.load_state_dict(critic.state_dict())
    pos = torch.randn(6, critic.state_dim)
    a = critic.denoising_score(pos, single.features().float(), torch.Generator().manual_seed(2))
    b = allc.denoising_score(pos, single.features().float(), torch.Generator().manual_seed(2))
    torch.testing.assert_close(a, b)
    with pytest.raises(ConfigError, match="dsm_obstacles"):
        CompositionalCritic(**KW, dsm_obstacles="some")
