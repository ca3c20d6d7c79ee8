"""The slalom follow-up: task generator, demonstrations, baselines' losses, the report's statistics."""
import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from settling.energies.analytic import ObstacleBarrier, Tension
from settling.errors import ConfigError
from settling.stats import wilson_interval
from settling.tasks.paths import path_length
from settling.tasks.slalom.core import (
    certificate_paths,
    class_init_paths,
    clearances,
    geometry,
    homotopy_class,
    is_valid,
    make_slalom_contexts,
    task_space,
)
from settling.tasks.slalom.planner import PlannerConfig, plan_demonstrations, shortest_classes
from settling.tasks.slalom.task import SlalomConfig as SlalomTaskConfig

TINY = SlalomTaskConfig(k_max=3, train_ks=[2, 3])


@pytest.mark.parametrize("k", [2, 3, 4, 5, 6, 8, 10])
def test_generator_guarantees_feasibility(k):
    t = SlalomTaskConfig()
    ctx = make_slalom_contexts(range(40), k, t)
    assert (ctx.n_obstacles == k).all() and ctx.mask.shape[1] == k
    _, min_dx, radius_range = geometry(t, k)
    assert (ctx.radii >= radius_range[0]).all() and (ctx.radii <= radius_range[1]).all()
    # Real obstacles never overlap and respect the x spacing.
    for b in range(len(ctx)):
        c, r = ctx.centres[b, :k].numpy(), ctx.radii[b, :k].numpy()
        d = np.linalg.norm(c[:, None] - c[None], axis=-1) + np.eye(k) * 1e9
        assert (d >= r[:, None] + r[None] + t.min_gap - 1e-12).all()
        assert (np.diff(c[:, 0]) >= min_dx - 1e-12).all()
    # At least one of the two certificate paths passes the shared validity rule in every context.
    cert = certificate_paths(task_space(t), ctx.centres, ctx.radii, ctx.mask, t.certificate_pad)
    ok = torch.stack([is_valid(cert[:, i], ctx, t.clearance) for i in range(2)], 1)
    assert ok.any(1).all()


def test_layouts_below_crowded_from_ignore_the_crowded_geometry():
    """The crowded geometry only exists for K >= crowded_from: changing it leaves K = 6 layouts as they were."""
    a = make_slalom_contexts(range(5), 6, SlalomTaskConfig())
    b = make_slalom_contexts(range(5), 6, SlalomTaskConfig(crowded_radius_range=[0.05, 0.06], crowded_min_dx=0.1))
    assert torch.equal(a.centres, b.centres) and torch.equal(a.radii, b.radii)


def test_too_many_obstacles_for_the_x_range_is_refused():
    t = SlalomTaskConfig(crowded_min_dx=0.3)
    with pytest.raises(ValueError, match="crowded_min_dx=0.3 apart do not fit"):
        make_slalom_contexts([0], 10, t)
    with pytest.raises(ValueError, match="outside 1..task.k_max=10"):
        make_slalom_contexts([0], 11, t)


def _via_polyline_lengths(ctx, b, offset):
    """Brute force: the via-point polyline length of every one of the 2^K classes of context b."""
    k = int(ctx.n_obstacles[b])
    c, r = ctx.centres[b, :k].numpy(), ctx.radii[b, :k].numpy()
    out = {}
    for code in range(1 << k):
        pts = [(-1.0, 0.0)] + [(c[j, 0], c[j, 1] + (1 if code >> j & 1 else -1) * (r[j] + offset)) for j in range(k)]
        pts = np.asarray(pts + [(1.0, 0.0)])
        via = pts[1:-1]
        inside = np.linalg.norm(via[:, None] - c[None], axis=-1) < r[None]
        np.fill_diagonal(inside, False)
        out[code] = np.inf if inside.any() else float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    return out


@pytest.mark.parametrize("k,m", [(3, 8), (6, 5), (8, 16)])
def test_k_best_classes_match_brute_force_enumeration(k, m):
    """The k-best dynamic programme returns exactly the m shortest class polylines of 2^K, in order."""
    ctx = make_slalom_contexts(range(100 * k, 100 * k + 6), k, SlalomTaskConfig())
    codes, lengths = shortest_classes(ctx, m, 0.08)
    for b in range(len(ctx)):
        brute = _via_polyline_lengths(ctx, b, 0.08)
        best = sorted(v for v in brute.values() if np.isfinite(v))[:m]
        got = lengths[b][torch.isfinite(lengths[b])].numpy()
        np.testing.assert_allclose(got, best, rtol=1e-12)
        for code, length in zip(codes[b].tolist(), lengths[b].tolist()):
            if math.isfinite(length):
                assert brute[code] == pytest.approx(length, rel=1e-12)


def test_early_stop_changes_no_path_that_keeps_moving():
    """Settling in rounds (paths below stop_tol freeze) equals one uninterrupted run for the paths that never
    froze, and a frozen path's gradient norm is below stop_tol."""
    t = SlalomTaskConfig()
    p = PlannerConfig(operator=replace(PlannerConfig().operator, steps=200, check_every=50, stop_tol=1e-4))
    op = p.operator
    ctx = make_slalom_contexts(range(6), 3, t)
    space = task_space(t)
    from settling.operator import settle
    from settling.tasks.slalom.planner import analytic_energy
    s0 = space.encode(class_init_paths(ctx, torch.zeros(6, dtype=torch.long), t.n_waypoints, p.init_offset))
    pin = space.pin
    energy = analytic_energy(space, t.energy)
    s, early = settle(s0, ctx, energy, steps=op.steps, lr=op.lr, clip=op.clip, pin=pin, stop_tol=op.stop_tol,
                      check_every=op.check_every)                  # what the planner runs
    ran = early.steps_used
    full, stats = settle(s0, ctx, energy, steps=op.steps, lr=op.lr, clip=op.clip, pin=pin)
    went_on = ran == op.steps
    assert torch.equal(s[went_on], full[went_on])
    _, g = energy.energy_and_grad(s[~went_on], ctx[~went_on])
    assert (torch.linalg.vector_norm(g.masked_fill(pin.mask, 0), dim=1) < op.stop_tol).all()


def test_generator_reports_an_impossible_layout():
    t = SlalomTaskConfig(radius_range=[0.6, 0.7], max_tries=20, min_dx=0.0)
    with pytest.raises(ValueError, match="no feasible slalom layout"):
        make_slalom_contexts([0], 4, t)


def test_validity_rule_and_class_codes_on_known_paths():
    t = SlalomTaskConfig()
    ctx = make_slalom_contexts([7], 3, t)
    x = torch.linspace(-1, 1, 64, dtype=torch.float64)
    high = torch.stack((x, 0.9 * torch.ones_like(x)), -1)[None]
    through = torch.stack((x, ctx.centres[0, 0, 1].expand_as(x)), -1)[None]   # passes through obstacle 0's centre
    assert is_valid(high, ctx) and not is_valid(through, ctx)
    assert int(homotopy_class(high, ctx)) == 0b111
    low = high * torch.tensor([1.0, -1.0], dtype=torch.float64)
    assert int(homotopy_class(low, ctx)) == 0
    # Clearance from geometry alone: distance to the centre minus the radius.
    p = torch.tensor([[[0.0, 0.0]]], dtype=torch.float64)
    want = (p[0, 0] - ctx.centres[0, :3]).norm(dim=-1) - ctx.radii[0, :3]
    assert torch.allclose(clearances(p, ctx)[0, 0, :3], want)
    assert torch.isinf(clearances(p, ctx)[0, 0, 3:]).all()        # padding never collides
    assert path_length(high).item() == pytest.approx(2.0)


def test_class_initialisations_pass_their_gates():
    ctx = make_slalom_contexts(range(5), 3, TINY)
    codes = torch.tensor([0, 1, 2, 5, 7])
    paths = class_init_paths(ctx, codes, 2001, offset=0.08)
    for b in range(5):
        for k in range(3):
            cx, cy, r = ctx.centres[b, k, 0], ctx.centres[b, k, 1], ctx.radii[b, k]
            y = np.interp(float(cx), paths[b, :, 0].numpy(), paths[b, :, 1].numpy())
            side = 1 if (int(codes[b]) >> k) & 1 else -1
            assert y == pytest.approx(float(cy + side * (r + 0.08)), abs=2e-3)
    assert (homotopy_class(paths, ctx) == codes).all()


def test_barrier_with_per_obstacle_radii_matches_brute_force(central_differences):
    t = SlalomTaskConfig()
    space = task_space(t)
    ctx = make_slalom_contexts(range(3), 4, t)
    s = 0.2 * torch.randn(3, space.dim, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    bar = ObstacleBarrier(space, 30.0, margin=0.05)
    wp = space.decode(s)
    d = (wp[:, :, None] - ctx.centres[:, None]).norm(dim=-1)
    want = 30.0 * (torch.relu(ctx.radii[:, None] + 0.05 - d) * ctx.mask[:, None]).pow(2).sum((1, 2))
    assert torch.allclose(bar(s, ctx), want, atol=1e-6)
    _, g = bar.energy_and_grad(s, ctx)
    assert torch.allclose(g, central_differences(lambda v: bar(v, ctx), s), atol=1e-5)


def test_tension_closed_form_and_gradient(central_differences):
    space = task_space(SlalomTaskConfig())
    ten = Tension(space, 1.0)
    flat = torch.zeros(1, space.dim, dtype=torch.float64)
    assert ten(flat, None).item() == pytest.approx(4.0)            # a straight path of length 2: L^2
    s = 0.3 * torch.randn(4, space.dim, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    wp = space.decode(s)
    assert (ten(s, None) >= path_length(wp) ** 2 - 1e-9).all()     # Cauchy-Schwarz
    _, g = ten.energy_and_grad(s, None)
    assert torch.allclose(g, central_differences(lambda v: ten(v, None), s), atol=1e-5)


def test_demonstration_classes_are_distinct_and_valid():
    t = SlalomTaskConfig()
    ctx = make_slalom_contexts(range(12), 4, t)
    d = plan_demonstrations(ctx, t, t.energy, t.planner)
    assert (d["n_demos"] >= 1).all()
    wp = task_space(t).decode(d["states"])
    sub = ctx[d["context"]]
    assert is_valid(wp, sub, t.clearance).all()
    assert (homotopy_class(wp, sub) == d["code"]).all()
    for b in range(len(ctx)):
        codes = d["code"][d["context"] == b].tolist()
        assert len(codes) == len(set(codes))
    assert torch.allclose(d["length"], path_length(wp).float().double(), atol=1e-5)


def _mdn_kwargs(n_knots):
    """An MDN's space and features on slalom: n_knots spline heights, 3 obstacle slots (12 features)."""
    from settling.tasks.slalom.task import SlalomTask
    return SlalomTask(SlalomTaskConfig(k_max=3, train_ks=[3], n_knots=n_knots)).model_kwargs()


def test_mdn_loss_is_finite_for_extreme_inputs():
    from settling.models.mdn import MDN
    torch.manual_seed(0)
    mdn = MDN(**_mdn_kwargs(9), components=4, hidden=16, depth=2)
    with torch.no_grad():
        for p in mdn.net.parameters():
            p.mul_(50.0)                                            # huge logits, means and log-scales
    feats = torch.cat((1e4 * torch.randn(8, 12), torch.zeros(8, 12)))
    z = torch.cat((1e4 * torch.randn(8, mdn.n_free), torch.zeros(8, mdn.n_free)))
    nll = mdn.nll(feats, z)
    assert torch.isfinite(nll).all()
    nll.mean().backward()
    assert all(torch.isfinite(p.grad).all() for p in mdn.net.parameters())


def test_mdn_log_likelihood_matches_scipy():
    from scipy.stats import multivariate_normal

    from settling.models.mdn import MDN
    torch.manual_seed(1)
    mdn = MDN(**_mdn_kwargs(7), components=3, hidden=16, depth=1).double()
    feats, z = torch.randn(2, 12, dtype=torch.float64), torch.randn(2, mdn.n_free, dtype=torch.float64)
    log_pi, mu, sigma = (t.detach() for t in mdn.params(mdn.encode(feats)))
    for b in range(2):
        dens = sum(math.exp(log_pi[b, j]) * multivariate_normal(mu[b, j].detach().numpy(),
                                                                 np.diag(sigma[b, j].detach().numpy() ** 2)).pdf(z[b].numpy())
                   for j in range(3))
        assert mdn.nll(feats, z)[b].item() == pytest.approx(-math.log(dens), rel=1e-8)


def test_wilson_interval_matches_scipy_for_known_counts():
    from scipy.stats import binomtest
    for k, n in [(0, 500), (1, 500), (250, 500), (495, 500), (500, 500), (57, 100), (3, 7)]:
        ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        lo, hi = wilson_interval(k, n)
        assert lo == pytest.approx(ref.low, abs=1e-9) and hi == pytest.approx(ref.high, abs=1e-9)


def test_report_row_counts_and_intervals():
    from settling.tasks.slalom.task import SlalomTask
    valid = torch.tensor([True] * 7 + [False] * 3)
    sc = {"valid": valid, "length_ratio": torch.linspace(1.0, 1.9, 10, dtype=torch.float64),
          "smoothness": torch.ones(10, dtype=torch.float64), "diverged": torch.zeros(10, dtype=torch.bool),
          "collision_intensity": torch.zeros(10, dtype=torch.float64)}
    r = SlalomTask(TINY).summarise(sc, None)
    assert (r["valid"], r["n"], r["success"]) == (7, 10, 0.7)
    assert r["wilson95"] == list(wilson_interval(7, 10))
    assert r["length_ratio_valid"]["p50"] == pytest.approx(1.3)   # the median of the 7 valid ones: 1.0 .. 1.6
    assert r["length_within_5pct"] == pytest.approx(1 / 7)


MODELS = ("mse", "mse_set", "critic", "comp_critic", "mdn", "mdn_set", "mdn_set_k16", "mdn_set_w256", "ddpm",
          "ddpm_set", "ibc", "ibc_set", "flow_set", "comp_critic_t0")
TINY_OVERRIDES = [
    "experiment=slalom_full", "task.k_max=3", "task.train_ks=[2]", "eval.ks=[2,3]", "sensitivity_k=2",
    "eval.n=6", "task.reference_classes=8",
    "task.data.contexts=24", "task.data.heldout=6", "draws=2", "sigmas=[0.0,0.1]",
    "operator.steps=10", "task.planner.operator.steps=60", "alignment_contexts=3", "progress=false",
    "steps_sweep=[2,5]",
    *[f"models.{m}.trainer.tensorboard=false" for m in MODELS], "tensorboard=false", "figures.formats=[png]",
    "sweep_contexts=4", "compute_sweep.sample_steps=[10,50]", "compute_sweep.starts=[1,2]",
    "compute_sweep.settle_fractions=[0.5,1.0]", "compute_sweep.small=[[1,2]]",
    *[f"models.{m}.trainer.steps=20" for m in ("mse", "critic", "mdn", "ddpm", "mse_set", "mdn_set", "ddpm_set",
                                               "mdn_set_k16", "mdn_set_w256", "comp_critic", "flow_set",
                                               "comp_critic_t0", "comp_critic_t2")],
    "models.ddpm.model.diffusion_steps=50", "models.ddpm_set.model.diffusion_steps=50",
    "models.ibc.trainer.steps=10", "models.ibc_set.trainer.steps=10",
    "methods.sample-ibc-flat.langevin_steps=3", "methods.sample-ibc-flat.samples=8", "models.ibc.model.negatives=8",
    "methods.sample-ibc.langevin_steps=3", "methods.sample-ibc.samples=8", "models.ibc_set.model.negatives=8",
    "task.pairs.candidates_per_context=16",
    "models.comp_critic.mining.every=10", "models.comp_critic.mining.contexts=8",
    *[f"methods.{m}.operator.steps=10" for m in ("settle-mse-comp-k100", "settle-mdn8-comp-k100",
                                                 "settle-mdn16-comp-k12",
                                                 "settle-mdn4-comp-k100", "settle-ddpm4-comp-k100",
                                                 "settle-mdn16-comp-tol", "settle-mdn16-compt0-tol",
                                                 "settle-mdn16-compt2-tol", "settle-ddpm16-comp-tol",
                                                 "settle-mdn8ddpm8-comp-tol", "settle-mdn4-comp-tol")],
    *[f"models.{m}.mining.{k}" for m in ("comp_critic_t0", "comp_critic_t2") for k in ("every=10", "contexts=8")],
    "models.comp_critic_t0.mining.method.operator.steps=10", "models.comp_critic_t2.mining.method.operator.steps=10",
]
# name -> (stochastic?, reads any K?) of every default method
METHODS = {"predict-mse-flat": (False, False), "predict-mdn-flat": (False, False), "sample-mdn-flat": (True, False),
           "sample-ddpm-flat": (True, False), "sample-ibc-flat": (True, False),
           "settle-mse-critic-fixed-flat": (True, False), "settle-mdn-critic-fixed-flat": (True, False),
           "settle-mse-analytic-fixed-flat": (True, False), "predict-mse": (False, True),
           "predict-mdn": (False, True), "sample-mdn": (True, True), "sample-ddpm": (True, True),
           "sample-ddpm-best8": (True, True), "sample-ibc": (True, True), "settle-mse-comp-k100": (True, True),
           "settle-mdn8-comp-k100": (True, True), "settle-ddpm4-comp-k100": (True, True),
           "settle-mdn8-analytic-fixed": (True, True), "settle-mse-analytic-fixed": (True, True),
           "settle-mdn16-comp-k12": (True, True), "sample-flow": (True, True), "settle-mdn16-comp-tol": (True, True),
           "settle-mdn16-compt0-tol": (True, True), "settle-mdn16-compt2-tol": (True, True),
           "settle-ddpm16-comp-tol": (True, True), "settle-mdn8ddpm8-comp-tol": (True, True),
           "settle-ddpm16-analytic-fixed": (True, True), "settle-ddpm16-comp-k12": (True, True)}


def test_every_method_runs_end_to_end_on_a_tiny_config(compose_cfg, tmp_path):
    """Trained on K = 2 only, evaluated on K = 2 and 3: the flat models are n/a at K = 3, with the reason;
    the set-encoder and compositional ones run at both."""
    from settling.experiments.evaluator import evaluate
    cfg = compose_cfg("eval", TINY_OVERRIDES + [f"task.data.cache_dir={tmp_path / 'cache'}"])
    assert set(cfg.run) == set(METHODS)
    metrics = evaluate(cfg, tmp_path / "run")
    saved = json.loads((tmp_path / "run" / "metrics.json").read_text())
    for k in ("2", "3"):
        assert set(saved["per_k"][k]["methods"]) == set(METHODS)
        for name, r in saved["per_k"][k]["methods"].items():
            stochastic, any_k = METHODS[name]
            if k == "3" and not any_k:
                assert "1 obstacle slots" in r["n/a"] or "2 obstacle slots" in r["n/a"], (name, r)
                continue
            assert r["n"] == 6 and 0 <= r["wilson95"][0] <= r["success"] <= r["wilson95"][1] <= 1
            assert r["net_evals_per_context"] >= 1
            if "multistart" in r:
                assert r["multistart"]["starts"] in (4, 8, 16) and "coverage" not in r
                assert r["any_of_n"] == r["multistart"]["anchors"]["any_of_n"] == r["multistart"]["oracle_success"]
            elif stochastic:
                assert r["coverage"]["draws"] == r["coverage"]["anchors"]["n"] == 2
                assert r["coverage"]["anchors"]["free_fraction"] == r["coverage"]["success_over_draws"]
                assert r["success"] <= 2 * r["any_of_n"] and r["any_of_n"] >= r["success"]
    ms = saved["per_k"]["3"]["methods"]["settle-mdn8-comp-k100"]
    assert ms["multistart"]["starts"] == 8 and ms["success"] <= ms["multistart"]["oracle_success"]
    split = ms["multistart"]["failures"]           # the failures, three ways: they sum to the row's own
    assert split["n"] - split["failed"] == ms["valid"]
    assert split["no_start"] + split["settling_broke"] + split["selection"] == split["failed"]
    for k in ("2", "3"):                       # the lowest energy picks: no valid start is below the returned one
        for r in saved["per_k"][k]["methods"].values():
            detail = r.get("multistart", {}).get("failures", {}).get("selection_detail")
            if detail is not None:
                assert detail["contexts"] <= r["multistart"]["failures"]["selection"]
                assert detail["contexts"] == 0 or detail["energy_gap"]["p0"] >= 0
    assert set(saved["sensitivity"]) == {"settle-mse-critic-fixed-flat", "settle-mdn-critic-fixed-flat",
                                         "settle-mse-analytic-fixed-flat",
                                         "settle-mse-comp-k100", "settle-mse-analytic-fixed"}
    assert set(saved["alignment"]) == {"settle-mse-critic-fixed-flat", "settle-mdn-critic-fixed-flat",
                                       "settle-mse-comp-k100",
                                       "settle-mdn8-comp-k100", "settle-mdn16-comp-k12", "settle-ddpm4-comp-k100",
                                       "settle-mdn16-comp-tol", "settle-mdn16-compt0-tol",
                                       "settle-mdn16-compt2-tol", "settle-ddpm16-comp-tol",
                                       "settle-mdn8ddpm8-comp-tol", "settle-ddpm16-comp-k12"}
    single, multi = saved["alignment"]["settle-mse-comp-k100"], saved["alignment"]["settle-mdn8-comp-k100"]
    assert (single["paths"], single["steps"], single["lemma"]["steps"]) == (3, 10, 3 * 10)
    assert (multi["paths"], multi["lemma"]["steps"]) == (1 * 8, 1 * 8 * 10)          # ceil(3 / 8) contexts x 8 starts
    assert multi["lemma"]["eta_L"]["max"] > 0 and isinstance(multi["lemma"]["stable"], bool)
    by_term = multi["by_term"]
    assert set(by_term) == {"constraint_vs_barrier", "quality_vs_tension", "total_vs_analytic"}
    assert sum(by_term["total_vs_analytic"][r]["states"] for r in ("colliding", "margin", "free")) <= 8 * 11
    assert "by_term" in saved["alignment"]["settle-mse-critic-fixed-flat"] and \
        set(saved["alignment"]["settle-mse-critic-fixed-flat"]["by_term"]) == {"total_vs_analytic"}   # flat: no parts
    for name, rows in saved["success_vs_steps"].items():     # every tolerance-stopped method, along one run
        assert [r["steps"] for r in rows] == [2, 5, "converged"] and rows[-1]["steps_used"]["max"] <= 10, name
    assert "settle-mdn16-comp-tol" in saved["success_vs_steps"] and "settle-mdn8-comp-k100" not in saved["success_vs_steps"]
    sweep = saved["compute_sweep"]
    assert [r["steps"] for r in sweep["sample-ddpm"]] == [10, 50]
    assert [r["starts"] for r in sweep["sample-ddpm-best8"]] == [1, 2]
    for fig in ("validity_vs_k", "validity_vs_compute", "examples", "failure_split"):
        assert (tmp_path / "run" / "figures" / f"{fig}.png").exists()
    table = (tmp_path / "run" / "table.md").read_text()
    assert "Settling broke it" in table and "Selection's loss (points)" in table
    assert "Slalom K = 3" in table and "n/a: a flat model reads" in table
    assert metrics["objective"] == saved["per_k"]["3"]["methods"]["settle-mdn8-comp-k100"]["success"]

    # A second run reuses the trained models, also when only the evaluated K's change, and refuses them
    # once their config changes.
    models = tmp_path / "run" / "models"
    some = ["predict-mse-flat", "sample-mdn-flat", "settle-mdn8-comp-k100", "sample-ibc"]
    again = evaluate(compose_cfg("eval", TINY_OVERRIDES + [f"task.data.cache_dir={tmp_path / 'cache'}",
                                                           f"models_dir={models}", "eval.ks=[3,2]",
                                                           f"run=[{','.join(some)}]"]), tmp_path / "run2")
    assert set(again["training"]) == {"mse", "mdn", "mdn_set", "comp_critic", "ibc_set"}
    assert all(t["reused"] for t in again["training"].values())
    for k in ("2", "3"):
        for name in some:
            a, b = again["per_k"][k]["methods"][name], saved["per_k"][k]["methods"][name]
            assert a.get("valid") == b.get("valid") and a.get("n/a") == b.get("n/a")
    from settling.errors import CheckpointError
    with pytest.raises(CheckpointError, match="trained under another record"):
        evaluate(compose_cfg("eval", TINY_OVERRIDES + [f"task.data.cache_dir={tmp_path / 'cache'}", f"models_dir={models}",
                                                       "models.mse.model.hidden=32"]), tmp_path / "run3")


def test_bad_slalom_config_names_the_key(compose_cfg, tmp_path):
    from settling.experiments.evaluator import evaluate
    cfg = compose_cfg("eval", ["experiment=slalom", "run=[predict-mse,nonsense]"])
    with pytest.raises(ConfigError, match="run lists 'nonsense'"):
        evaluate(cfg, tmp_path)


def test_anchors_metrics_on_known_samples():
    from settling.experiments.analysis import anchors_metrics
    valid = torch.tensor([[True, False], [False, False], [False, True]])
    collision = torch.tensor([[0.0, 0.5], [0.25, 0.25], [1.0, 0.0]], dtype=torch.float64)
    paths = torch.zeros(3, 2, 4, 2, dtype=torch.float64)
    paths[0, 1, :, 1] = 2.0                                   # context 0: y differs by 2 between the samples
    m = anchors_metrics(valid, collision, paths)
    assert m["n"] == 2 and m["any_of_n"] == pytest.approx(2 / 3) and m["free_fraction"] == pytest.approx(2 / 6)
    assert m["collision_intensity"] == pytest.approx(2.0 / 6)
    assert m["waypoint_variance"] == pytest.approx((1.0 + 0 + 0) / 3)   # var of {0, 2} is 1 at every waypoint
    assert m["diverged_samples"] == 0


def test_anchors_metrics_set_a_diverged_sample_aside_and_count_it():
    """A sample with a NaN (a diverged run) leaves the variance finite, over the other contexts, and is counted."""
    from settling.experiments.analysis import anchors_metrics
    valid = torch.zeros(3, 2, dtype=torch.bool)
    collision = torch.zeros(3, 2, dtype=torch.float64)
    paths = torch.zeros(3, 2, 4, 2, dtype=torch.float64)
    paths[0, 1, :, 1] = 2.0                                   # context 0: variance 1 at every waypoint
    paths[2, 0, 3, 0] = float("nan")                          # context 2: one sample diverged
    m = anchors_metrics(valid, collision, paths)
    assert m["waypoint_variance"] == pytest.approx((1.0 + 0) / 2)       # over contexts 0 and 1
    assert m["diverged_samples"] == 1
    paths[:, 0, 0, 0] = float("inf")                          # every context has a diverged sample
    assert anchors_metrics(valid, collision, paths)["waypoint_variance"] is None
