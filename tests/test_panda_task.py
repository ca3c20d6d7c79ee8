"""The Panda task's plug-in parts, on the two committed problems (cage 1, table_pick 58):

- ``resample`` keeps every vertex of the planner's path, in order, with the waypoint count asked for;
- the planner's paths start at the start, end at the goal and pass the judge, and the same seed gives the same
  paths whatever the number of worker processes (each problem is seeded by its position alone);
- the task's score is the judge's verdict: the straight line is valid on table_pick 58 and not on cage 1;
- a context's path and state are inverse maps, and the straight line is the state 0;
- the compositional critic's obstacle energy of a scene is the sum of its energies of the scene's primitives one
  at a time (it composes over primitives), with either pair potential; the monotone one is positive and strictly
  decreasing in the clearance for any head parameters, so its obstacle energy is never negative;
- the training set: perturbed copies keep their start, have their goal re-solved by IK and free ends; every
  demonstration passes the judge; the critic's pairs put a demonstration against the straight line and bent
  copies of it; the validation split is exactly the training originals held out of training; near-miss bends
  are positives where the judge passes them and negatives where it rejects them.
"""
import dataclasses
import multiprocessing as mp
import os
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("pybullet")
pytest.importorskip("pytorch_kinematics")
pytest.importorskip("ompl")
from settling.errors import ConfigError  # noqa: E402
from settling.methods.settling import Settling  # noqa: E402
from settling.operator import OperatorConfig  # noqa: E402
from settling.tasks.panda import problems as P  # noqa: E402
from settling.models.critic import monotone_potential  # noqa: E402
from settling.tasks.panda.critic import PrimitiveCritic  # noqa: E402
from settling.tasks.panda.copies import ends_ok  # noqa: E402
from settling.tasks.panda.config import DataConfig  # noqa: E402
from settling.tasks.panda.energy import densify  # noqa: E402
from settling.tasks.panda.judge import Judge  # noqa: E402
from settling.tasks.panda.planner import PlannerConfig, _plan_one, plan_many, resample  # noqa: E402
from settling.tasks.panda.config import PairsConfig, PandaConfig  # noqa: E402
from settling.tasks.panda.task import PandaTask  # noqa: E402

FIX = Path(__file__).parent / "fixtures" / "panda"


@pytest.fixture(scope="module")
def probs():
    return P.load_problem(FIX, "cage", 1), P.load_problem(FIX, "table_pick", 58)


def make_task(probs, tmp, **cfg):
    cage, pick = probs
    split = {"cage": [cage], "table_pick": [pick]}
    return PandaTask(PandaConfig(cache_dir=str(tmp), **cfg), problems=(split, split), robot=FIX / "panda_spherized.urdf",
                     progress=False)


def test_resample_keeps_every_vertex_in_order():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(4, 7))
    w = resample(v, 16)
    assert w.shape == (16, 7)
    rows = [int(np.argmin(np.abs(w - x).sum(1))) for x in v]
    assert rows == sorted(rows) and rows[0] == 0 and rows[-1] == 15
    assert all(np.allclose(w[r], x) for r, x in zip(rows, v))
    length = lambda a: np.linalg.norm(np.diff(a, axis=0), axis=1).sum()   # noqa: E731
    assert np.isclose(length(w), length(v))                               # the same polyline


def _plan_in_a_fresh_world(conn, problem, cfg, seed):
    _plan_one(conn, problem, 1, cfg, 16, seed, Judge())      # in the forked child: a world of its own


def test_a_plan_on_the_inherited_world_is_the_plan_on_a_fresh_one(probs):
    """``plan_many``'s children plan on copies of one world built in the parent; the reference: a child that
    builds its own (the same seed, OMPL seeded before any of its generators exists)."""
    cfg = PlannerConfig(max_checks=20000, workers=2)
    got = plan_many(list(probs), cfg, waypoints=16, seed=3)
    ctx = mp.get_context("fork")
    for i, prob in enumerate(probs):
        recv, send = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_plan_in_a_fresh_world, args=(send, prob, cfg, 3 + i + 1))
        proc.start()
        send.close()
        (want,) = recv.recv()
        proc.join()
        assert (got[i]["path"] is None) == (want["path"] is None) and got[i]["checks"] == want["checks"]
        assert want["path"] is None or np.array_equal(got[i]["path"], want["path"])
    assert any(r["path"] is not None for r in got)


def test_planner_paths_are_valid_and_do_not_depend_on_the_workers(probs):
    cfg = PlannerConfig(max_checks=20000, workers=1)
    one = plan_many(list(probs), cfg, waypoints=16, seed=3)
    two = plan_many(list(probs), PlannerConfig(max_checks=20000, workers=2), waypoints=16, seed=3)
    assert any(r["path"] is not None for r in one)
    with Judge() as judge:
        for prob, a, b in zip(probs, one, two):
            assert (a["path"] is None) == (b["path"] is None)
            if a["path"] is not None:
                assert np.array_equal(a["path"], b["path"])
                assert np.allclose(a["path"][0], prob.start) and np.allclose(a["path"][-1], prob.goal)
                judge.set_scene(prob)
                assert judge.check(a["path"]).valid


def test_the_score_is_the_judges_verdict_on_the_straight_line(probs, tmp_path):
    task = make_task(probs, tmp_path)
    ctx = task.contexts()
    assert [task.problem(ctx, i).id for i in range(len(ctx))] == ["table_pick/0058", "cage/0001"]
    line = Settling(task.space, task.fixed_components()["straight"], None, OperatorConfig(steps=0, sigma=0.0))(ctx)
    sc = task.score(line, ctx)
    assert sc["valid"].tolist() == [True, False]
    assert torch.allclose(sc["length"], (ctx.goal - ctx.start).norm(dim=1))
    paths = ctx.straight()
    assert torch.equal(ctx.state_of(paths), torch.zeros(2, task.space.dim, dtype=torch.float64))
    s = torch.randn(2, task.space.dim, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert torch.allclose(ctx.state_of(ctx.path(s)), s)


def test_a_saved_paths_file_is_read_back_only_for_the_problems_it_holds(probs, tmp_path):
    task = make_task(probs, tmp_path)
    ctx = task.contexts()
    ids = [task.problem(ctx, i).id for i in range(len(ctx))]
    saved = {"problem": ids, "waypoints": ctx.straight(), "valid": torch.tensor([True, False])}
    torch.save(saved, tmp_path / "m.pt")
    back = task.saved_paths(tmp_path / "m.pt", ctx)
    assert back["problem"] == ids and torch.equal(back["waypoints"], saved["waypoints"])
    torch.save({**saved, "problem": ids[::-1]}, tmp_path / "swapped.pt")
    with pytest.raises(ConfigError, match="other problems than the ones asked for"):
        task.saved_paths(tmp_path / "swapped.pt", ctx)
    with pytest.raises(ConfigError, match="no paths file"):
        task.saved_paths(tmp_path / "none.pt", ctx)


class _NotData:
    pass


def _bad_paths(tmp_path, ids, paths):
    """{name: (file, what its one line says)}: paths files that are not a run's, each written under tmp_path."""
    good = {"problem": ids, "waypoints": paths, "valid": torch.tensor([True, False])}
    cases = {"short": ({**good, "waypoints": paths[:, :15]}, r"'waypoints' has shape \(2, 15, 7\), expected \(2, 16, 7\)"),
             "rows": ({**good, "waypoints": paths[:1]}, r"'waypoints' has shape \(1, 16, 7\), expected \(2, 16, 7\)"),
             "verdicts": ({**good, "valid": torch.tensor([1.0, 0.0])}, r"'valid' must be \(2,\) bool"),
             "keys": ({"problem": ids, "waypoints": paths}, r"holds \['problem', 'waypoints'\], not 'problem', "
                                                            r"'waypoints' and 'valid'"),
             "object": ({**good, "extra": _NotData()}, r"unreadable as data: UnpicklingError"),
             "list": ([1, 2], r"it holds list")}
    out = {}
    for name, (obj, what) in cases.items():
        torch.save(obj, tmp_path / f"{name}.pt")
        out[name] = (tmp_path / f"{name}.pt", what)
    (tmp_path / "text.pt").write_text("not a torch file")
    out["text"] = (tmp_path / "text.pt", r"unreadable as data")
    return out


def test_a_paths_file_of_the_wrong_shape_or_not_data_is_one_line(probs, tmp_path):
    task = make_task(probs, tmp_path)
    ctx = task.contexts()
    ids = [task.problem(ctx, i).id for i in range(len(ctx))]
    for name, (path, what) in _bad_paths(tmp_path, ids, ctx.straight()).items():
        with pytest.raises(ConfigError, match=what) as err:
            task.saved_paths(path, ctx)
        assert "\n" not in str(err.value) and str(path) in str(err.value), name


@pytest.mark.parametrize("name", ["panda_refine", "panda_modes"])
def test_each_analysis_refuses_a_bad_paths_file_in_one_line_before_any_work(tmp_path, name):
    """Before the task is built: the cache here holds no problems and pip's index is unreachable, so any work
    would be a fetch error, not the paths file's line."""
    import subprocess
    import sys
    run = tmp_path / "run"
    (run / "paths").mkdir(parents=True)
    path = run / "paths" / "predict-mse.pt"
    torch.save({"problem": ["box/0001"], "waypoints": torch.zeros(1, 9, 7), "valid": torch.tensor([True])}, path)
    root = Path(__file__).resolve().parents[1]
    argv = [f"experiment={name}", f"source={run}", "row=predict-mse", f"task.cache_dir={tmp_path / 'empty'}",
            f"hydra.run.dir={tmp_path / 'out'}"]
    r = subprocess.run([sys.executable, str(root / "eval" / "evaluate.py"), *argv], capture_output=True, text=True,
                       timeout=300, env={**os.environ, "PIP_INDEX_URL": "http://127.0.0.1:9/simple",
                                         "PIP_EXTRA_INDEX_URL": ""})
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert r.returncode == 2 and lines == [f"error: {path}: 'waypoints' has shape (1, 9, 7), expected (1, 16, 7) (its 1 "
                                           f"problems, task.waypoints=16, 7 joints): pass a paths file of this task's runs"]
    assert not (tmp_path / "empty").exists()


@pytest.mark.parametrize("pair,goal_input", [("free", False), ("monotone", False), ("monotone", True)])
def test_the_critic_composes_over_primitives(probs, tmp_path, pair, goal_input):
    task = make_task(probs, tmp_path)
    torch.manual_seed(0)
    critic = PrimitiveCritic(**task.model_kwargs(), reach=0.3, pair=pair, goal_input=goal_input)
    ctx = task.contexts()[torch.tensor([1])]                               # cage 1: 8 primitives
    feats = ctx.features().float()
    q = ctx.path(0.2 * torch.randn(1, task.space.dim, generator=torch.Generator().manual_seed(1), dtype=torch.float64))
    whole = critic.obstacle_energy(q.float(), feats)
    n = int(ctx.real.sum())
    parts = []
    for k in range(n):
        one = feats.clone().reshape(1, -1)
        tok = one[:, 14:].reshape(1, -1, 14)
        keep = torch.zeros(tok.shape[1], dtype=torch.bool)
        keep[k] = True
        tok[:, ~keep] = 0.0
        parts.append(critic.obstacle_energy(q.float(), one))
    assert float(whole.detach().abs()) > 0
    assert torch.allclose(whole, torch.stack(parts).sum(0), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("pair", ["free", "monotone"])
def test_the_critic_evaluates_each_distinct_pair_once_as_the_sum_over_every_occurrence_says(probs, tmp_path, pair):
    """The docstring's sum, written out: every (configuration, sphere, primitive) occurrence with its own kind
    and potential. The critic computes a pair's kind once and gathers it; energy, state gradient and parameter
    gradients agree."""
    from settling.tasks.panda.energy import path_pairs, primitives_from_features
    task = make_task(probs, tmp_path)
    torch.manual_seed(0)
    critic = PrimitiveCritic(**task.model_kwargs(), reach=0.3, pair=pair, goal_input=True, substeps=2)
    ctx = task.contexts()
    rep = ctx[torch.arange(2).repeat(3)]
    s = (0.3 * torch.randn(6, task.space.dim, generator=torch.Generator().manual_seed(4))).requires_grad_(True)
    feats = rep.features().float()

    def every_occurrence(state):
        q = critic.path(state, feats)
        prims = primitives_from_features(feats)
        row, sphere, prim, clear, weight = path_pairs(q, critic.arm, prims, critic.reach, critic.substeps)
        win = (1 - (clear.clamp(min=0) / critic.reach).clamp(max=1.0) ** 2) ** 2
        kind = torch.cat(((critic.arm.radii[sphere] / 0.1)[:, None], prims["is_box"][row, prim].float()[:, None],
                          torch.nn.functional.one_hot(critic.arm.index[sphere], critic.n_links).float(),
                          (critic.goal_clearance(q, prims, row, sphere, prim) / critic.scale)[:, None]), 1)
        x = clear / critic.scale
        phi = (critic.phi(torch.cat((x[:, None], kind), 1)).squeeze(-1) if pair == "free"
               else monotone_potential(x, critic.phi(kind)))
        return row, win * phi * weight

    def summed(state):
        row, term = every_occurrence(state)
        return torch.zeros(len(state)).index_add(0, row, term)

    got, want = critic.obstacle_energy(critic.path(s, feats), feats), summed(s)
    assert float(want.detach().abs().min()) > 0 and torch.allclose(got, want, rtol=1e-5, atol=1e-6)
    row, term = every_occurrence(s)                  # the largest single term, path by path, 0 where none is positive
    worst = torch.stack([term[row == b].max().clamp(min=0) for b in range(len(s))])
    assert torch.allclose(critic.max_term(s, rep), worst.float(), rtol=1e-5, atol=1e-7)
    params = list(critic.phi.parameters())
    g_got = torch.autograd.grad(got.sum(), [s, *params])
    g_want = torch.autograd.grad(summed(s).sum(), [s, *params])
    for a, b in zip(g_got, g_want):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-6)


def test_the_monotone_pair_potential_is_positive_and_decreasing_in_the_clearance(probs, tmp_path):
    g = torch.Generator().manual_seed(0)
    heads = 3 * torch.randn(50, 12, generator=g, dtype=torch.float64)          # 50 random pair kinds, 4 heads
    x = torch.linspace(-3, 3, 61, dtype=torch.float64)
    phi = torch.stack([monotone_potential(torch.full((50,), float(v), dtype=torch.float64), heads) for v in x], 1)
    assert bool((phi > 0).all()) and bool((torch.diff(phi, dim=1) < 0).all())
    task = make_task(probs, tmp_path)
    torch.manual_seed(0)
    critic = PrimitiveCritic(**task.model_kwargs(), reach=0.3, pair="monotone")
    ctx = task.contexts()
    s = 0.5 * torch.randn(64, task.space.dim, generator=g, dtype=torch.float64)
    rep = ctx[torch.arange(2).repeat(32)]                                        # each problem 32 times
    e = critic.obstacle_energy(rep.path(s).float(), rep.features().float())
    assert bool((e >= 0).all()) and bool((e > 0).any())


def test_the_critics_goal_input_is_the_goals_clearance_of_each_pair(probs, tmp_path):
    """Against every (sphere, primitive) clearance of the goal configuration, from the analytic energy's
    all-pairs diagnostic (another code path: the signed distance of every pair at once)."""
    task = make_task(probs, tmp_path)
    critic = PrimitiveCritic(**task.model_kwargs(), reach=0.3, pair="monotone", goal_input=True)
    ctx = task.contexts()
    s = 0.2 * torch.randn(len(ctx), task.space.dim, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    q = ctx.path(s).float()
    feats = ctx.features().float()
    from settling.tasks.panda.energy import near_pairs, primitives_from_features
    prims = primitives_from_features(feats)
    row, _, sphere, prim, _ = near_pairs(critic.arm.centres(q[:, 1:-1]), critic.arm, prims, critic.reach)
    assert len(row) > 0
    got = critic.goal_clearance(q, prims, row, sphere, prim)
    every = task.analytic_energy().clearance(ctx.path(s)[:, -1:], ctx)[:, 0]               # (B, S, P)
    want = every[row, sphere, prim].clamp(-critic.reach, critic.reach).float()
    assert torch.allclose(got, want, atol=1e-5)


def test_the_terms_of_both_energies_add_up_to_their_totals_and_the_clearance_is_the_closest_pair(probs, tmp_path):
    """What the alignment by term reads: each energy's parts sum to its total (the critic's and the analytic
    one's), the analytic constraint part is its weighted collision term alone (0 on a path clear by the margin);
    and the energy's nearest clearance of a path is the smallest of every (sphere, primitive) pair over the
    configurations it reads, from the all-pairs diagnostic (another code path), +inf where none is within the
    margin."""
    task = make_task(probs, tmp_path)
    torch.manual_seed(0)
    critic = PrimitiveCritic(**task.model_kwargs(), reach=0.3, pair="monotone")
    analytic = task.analytic_energy()
    ctx = task.contexts()
    s = 0.3 * torch.randn(len(ctx), task.space.dim, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    for energy, rtol in ((critic, 1e-5), (analytic, 1e-12)):
        t = energy.terms()
        assert set(t) == {"constraint", "quality", "total"}
        assert torch.allclose(t["constraint"](s, ctx) + t["quality"](s, ctx), t["total"](s, ctx), rtol=rtol)
    q = ctx.path(s)
    assert torch.equal(analytic.terms()["constraint"](s, ctx), analytic.collision * analytic.collision_term(q, ctx))
    e = task.t.energy
    dense, _ = densify(q, e.substeps, e.ends)
    every = analytic.clearance(dense[:, 1:-1], ctx).flatten(1).amin(1)                   # (B,) every pair
    want = torch.where(every < e.margin, every, torch.full_like(every, float("inf")))
    got = analytic.nearest(s, ctx)
    assert bool(torch.isfinite(got).any()) and torch.allclose(got, want, rtol=1e-9)
    away = dataclasses.replace(ctx, position=ctx.position + 100.0)       # every primitive 100 m off
    assert bool(torch.isinf(analytic.nearest(s, away)).all())
    assert bool((analytic.terms()["constraint"](s, away) == 0).all())


def test_the_critics_known_limit_term_is_not_trained(probs, tmp_path):
    task = make_task(probs, tmp_path)
    kw = dict(**task.model_kwargs(), reach=0.3, substeps=2)
    torch.manual_seed(0)
    plain = PrimitiveCritic(**kw)
    torch.manual_seed(0)
    bounded = PrimitiveCritic(**kw, limits=1000.0)
    ctx = task.contexts()
    s = 0.2 * torch.randn(2, task.space.dim, generator=torch.Generator().manual_seed(2))
    q = ctx.path(s.double())
    q_out = q.clone()
    q_out[:, 1:-1, 3] = 0.25                                       # joint 4 beyond its URDF upper limit 0 at 14 waypoints
    s_out = ctx.state_of(q_out).float()
    lo, hi = plain.lower.to(q.dtype), plain.upper.to(q.dtype)
    excess = 1000.0 * ((q_out - hi).clamp(min=0) + (lo - q_out).clamp(min=0)).pow(2).sum((1, 2))
    assert float(excess.min()) >= 1000.0 * 14 * 0.25 ** 2                  # joint 4's excess alone
    assert torch.allclose(bounded(s_out, ctx) - plain(s_out, ctx), excess.float(), rtol=1e-4)
    assert torch.equal(bounded.trained_energy(s_out, ctx), plain.trained_energy(s_out, ctx))     # what the loss reads
    assert torch.equal(bounded.trained_energy(s_out, ctx), plain(s_out, ctx))


def test_training_set_copies_demonstrations_and_pairs(probs, tmp_path):
    data = DataConfig(variants=1, repeats=1, heldout=0.5, planner=PlannerConfig(max_checks=20000, workers=2))
    task = make_task(probs, tmp_path, data=data)
    train = task.training_problems()
    assert [p.copy for p in train] == [0, 1, 0, 1]                          # cage 1, its copy, table_pick 58, its copy
    with Judge() as judge:
        for orig, copy in ((train[0], train[1]), (train[2], train[3])):
            assert copy.start == orig.start and copy.goal != orig.goal and copy.obstacles != orig.obstacles
            assert ends_ok(copy, judge, data.max_goal_depth)
    d, _ = task.training_set()
    assert len(d["paths"]) >= 1
    with Judge() as judge:
        for path, i in zip(d["paths"].numpy(), d["problem"].tolist()):
            judge.set_scene(train[i])
            assert judge.check(path).valid
    tr, ho = task.training_data("demonstrations")
    assert len(tr) + len(ho) == len(d["paths"])
    val = task.contexts("validation")                                   # the held-out training originals, no other
    held = [(p.family, p.index, p.copy) for p, h in zip(train, d["heldout"].tolist()) if h and p.copy == 0]
    assert sorted(held) == sorted((q.family, q.index, q.copy) for q in (task.problem(val, i) for i in range(len(val))))
    assert 0 < len(val) < len(train)
    with pytest.raises(ConfigError, match="split"):
        task.contexts("heldout")
    near = make_task(probs, tmp_path, data=data, pairs=PairsConfig(near_sigmas=[0.03, 0.3], near_per_sigma=2))
    npairs, _ = near.training_data("critic_pairs")                   # the same cached training set
    C, Q = len(npairs), npairs.negatives.shape[1] - 4
    assert npairs.positives.shape[1] == 5 and Q == 1 + len(near.t.pairs.sigmas) * near.t.pairs.per_sigma
    info = npairs.info["near"]
    assert info["valid"] > 0 and info["rejected"] > 0 and info["bends"] == 4 * C and info["valid"] + info["rejected"] == info["bends"]
    demos = npairs.positives[:, :1]
    extra_pos = npairs.positives[:, 1:]
    extra_neg = npairs.negatives[:, Q:]
    is_demo = (extra_pos == demos).all(-1)
    is_bent = (extra_neg[:, :, None] == npairs.negatives[:, None, 1:Q]).all(-1).any(-1)
    assert int((~is_demo).sum()) == info["valid"] and int((~is_bent).sum()) == info["rejected"]
    ctx = npairs.contexts
    for slots, keep, verdict in ((extra_pos, ~is_demo, True), (extra_neg, ~is_bent, False)):
        c, k = keep.nonzero(as_tuple=True)
        if len(c):
            judged = near.judge_paths(ctx[c].path(slots[c, k].double()), ctx[c])["valid"]
            assert bool((judged == verdict).all())
    pairs, _ = task.training_data("critic_pairs")
    if len(pairs):
        assert torch.equal(pairs.negatives[:, 0], torch.zeros_like(pairs.negatives[:, 0]))   # the straight line
        assert pairs.negatives.shape[1] == 1 + len(task.t.pairs.sigmas) * task.t.pairs.per_sigma


def test_the_planner_refuses_an_end_beyond_the_limits_at_once(probs):
    """table_pick 49's goal is above joint 4's limit: RRT-Connect would wait for a valid goal forever."""
    from dataclasses import replace
    from settling.tasks.panda.planner import Planner
    pick = probs[1]
    beyond = replace(pick, goal=(*pick.goal[:3], 0.02, *pick.goal[4:]))       # joint 4's upper limit is 0
    with Judge() as judge:
        vertices, checks = Planner(PlannerConfig(), judge).plan(beyond)
    assert vertices is None and checks <= 2


def test_a_subset_planned_at_its_offsets_gets_the_whole_sets_plans(probs):
    cfg = PlannerConfig(max_checks=20000, workers=2)
    whole = plan_many(list(probs), cfg, waypoints=16, seed=3, repeats=2)
    last = len(probs) - 1
    part = plan_many([probs[last]], cfg, waypoints=16, seed=3, repeats=2, offsets=[last])
    for a, b in zip(whole[2 * last:], part):
        assert (a["path"] is None) == (b["path"] is None) and a["checks"] == b["checks"]
        assert a["path"] is None or np.array_equal(a["path"], b["path"])
    with pytest.raises(ValueError, match="offsets"):
        plan_many(list(probs), cfg, waypoints=16, seed=3, offsets=[0])


def test_a_plan_longer_than_the_waypoints_is_shortened_and_laid_on_them_not_dropped(probs):
    """With 3 waypoints nearly every simplified path has too many vertices: the planner shortens it further and
    lays it on the waypoints by arc length (it had called a simplifier method ompl 2.0.1 lacks, and its process
    died); the judge then decides, and each try's record says why it failed."""
    from settling.tasks.panda.planner import Planner
    with Judge() as judge:
        planner = Planner(PlannerConfig(max_checks=20000, attempts=2), judge)
        for prob in probs[:3]:
            out = planner.solve(prob, waypoints=3)
            assert out["reason"] in (None, "no_plan", "rejected")
            if out["path"] is not None:
                assert out["path"].shape == (3, 7)
                assert np.allclose(out["path"][0], prob.start) and np.allclose(out["path"][-1], prob.goal)
            if out["found"]:
                assert out["vertices"] >= 2


class _Scores:
    """A scorer whose energy and worst term rank three candidates in opposite orders."""

    def __call__(self, states, ctx):
        return torch.arange(len(states), dtype=torch.float64) % 3

    def max_term(self, states, ctx):
        return 2.0 - torch.arange(len(states), dtype=torch.float64) % 3


def test_every_methods_pick_ranks_by_the_select_scores_and_every_rule_is_counted(probs, tmp_path):
    """The one selection rule of the Panda rows: the strict pick is the candidate the ``select`` scores rank first
    (the energy's lowest, or the worst term's), the verified one the same among the verdict's free candidates;
    ``by_select`` counts, for each rule, how many of its picks the judge passes; a rule naming a score the scorer
    lacks is refused."""
    from settling.tasks.panda.rows import select
    task = make_task(probs, tmp_path)
    ctx = task.contexts()
    g = torch.Generator().manual_seed(3)
    states = torch.stack([torch.zeros(2, task.space.dim, dtype=torch.float64),
                          0.4 * torch.randn(2, task.space.dim, generator=g, dtype=torch.float64),
                          0.8 * torch.randn(2, task.space.dim, generator=g, dtype=torch.float64)], 1)   # (2, 3, D)
    free = lambda s, c: torch.arange(len(s)) % 3 == 1                        # noqa: E731  the verdict frees the middle one
    by_energy = select(task, ctx, states, _Scores(), free, ("energy",))
    by_term = select(task, ctx, states, _Scores(), free, ("max_term",))
    assert by_energy["strict"].tolist() == [0, 0] and by_term["strict"].tolist() == [2, 2]
    assert by_energy["verified"].tolist() == [1, 1] == by_term["verified"].tolist()
    valid = by_energy["valid"]
    assert torch.equal(valid, by_term["valid"]) and valid[:, 0].tolist() == [True, False]   # the line: table_pick, cage
    assert by_term["by_select"] == by_energy["by_select"] == {
        "energy": {"strict": int(valid[:, 0].sum()), "verified": int(valid[:, 1].sum())},
        "max_term": {"strict": int(valid[:, 2].sum()), "verified": int(valid[:, 1].sum())},
        "max_term,energy": {"strict": int(valid[:, 2].sum()), "verified": int(valid[:, 1].sum())}}
    with pytest.raises(ConfigError, match="max_term"):
        select(task, ctx, states, lambda s, c: torch.zeros(len(s), dtype=torch.float64), free, ("max_term",))


def test_a_pick_reads_its_scorer_on_another_grid_and_the_settling_energy_keeps_its_own(probs, tmp_path):
    """``read_on_grid``: the same weights read at other substeps and ends give what the critic built with that
    grid gives, the original (the energy that settles) is untouched, and a scorer with no grid is refused; a
    multi-start's variants keep the pick's scorer."""
    from settling.tasks.panda.rows import read_on_grid
    task = make_task(probs, tmp_path)
    torch.manual_seed(0)
    critic = PrimitiveCritic(**task.model_kwargs(), reach=0.3, pair="monotone", goal_input=True)
    built = PrimitiveCritic(**task.model_kwargs(), reach=0.3, pair="monotone", goal_input=True, substeps=8, ends=16)
    built.load_state_dict(critic.state_dict())
    ctx = task.contexts()
    rep = ctx[torch.arange(2).repeat(3)]
    s = 0.3 * torch.randn(6, task.space.dim, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    fine = read_on_grid(critic, 8, 16)
    with torch.no_grad():
        assert torch.equal(fine(s, rep), built(s, rep)) and torch.equal(fine.max_term(s, rep), built.max_term(s, rep))
        assert not torch.equal(fine.max_term(s, rep), critic.max_term(s, rep))
    assert (critic.substeps, critic.ends) == (1, 0) and read_on_grid(critic) is critic
    with pytest.raises(ConfigError, match="score_substeps"):
        read_on_grid(lambda state, context: state.sum(1), 8)
