"""The planar arm (settling.tasks.arm): its geometry against independent facts, its data, its critic, and
``experiment=arm`` end to end with every model family and every kind of method."""
import json
import math

import numpy as np
import pytest
import torch
from helpers import compose

from settling.errors import ConfigError
from settling.experiments.evaluator import evaluate
from settling.operator import settle
from settling.tasks.arm.core import ArmGeometry, densify, forward_kinematics, judge, link_clearances, make_contexts
from settling.tasks.arm.critic import DiscCritic
from settling.tasks.arm.data import PlannerConfig, plan
from settling.tasks.arm.energy import ArmEnergy, EnergyConfig
from settling.tasks.arm.task import ArmTask

G = ArmGeometry()


def test_forward_kinematics_matches_closed_form_poses():
    q = torch.tensor([[0.0, 0.0, 0.0], [math.pi / 2, 0.0, 0.0], [0.0, math.pi / 2, -math.pi / 2]], dtype=torch.float64)
    tips = forward_kinematics(q, G.links)[:, -1]
    a, b, c = G.links
    want = torch.tensor([[a + b + c, 0.0], [0.0, a + b + c], [a + c, b]], dtype=torch.float64)
    torch.testing.assert_close(tips, want)


def test_link_clearance_is_the_distance_of_the_densest_sampling_of_each_link():
    rng = np.random.default_rng(0)
    q = torch.as_tensor(rng.uniform(-3, 3, (4, 5, 3)))
    centres = torch.as_tensor(rng.uniform(-1, 1, (4, 2, 2)))
    radii = torch.full((4, 2), 0.1, dtype=torch.float64)
    got = link_clearances(q, G.links, centres, radii, torch.ones(4, 2, dtype=torch.bool))      # (4, 5, 3, 2)
    joints = forward_kinematics(q, G.links)                                                  # (4, 5, 4, 2)
    t = torch.linspace(0, 1, 20001, dtype=torch.float64)[:, None]
    for link in range(3):
        a, b = joints[..., link, None, :], joints[..., link + 1, None, :]
        pts = a + t * (b - a)                                                                 # (4, 5, T, 2)
        d = torch.cdist(pts.reshape(20, -1, 2), centres.repeat_interleave(5, 0)).amin(1).reshape(4, 5, 2) - 0.1
        torch.testing.assert_close(got[:, :, link], d, atol=1e-4, rtol=0)


def test_every_drawn_context_needs_a_detour_and_has_clear_ends():
    ctx = make_contexts(range(30), 3, G)
    assert not judge(ctx.straight(), ctx, G)["valid"].any()
    ends = torch.stack((ctx.start, ctx.goal), 1)
    assert float(link_clearances(ends, G.links, ctx.centres, ctx.radii, ctx.mask).min()) >= G.end_clearance
    assert (ctx.mask.sum(1) == 3).all() and ctx.features().shape == (30, 6 + 4 * G.k_max)
    again = make_contexts(range(30), 3, G)                       # seed i is default_rng(i): the same contexts
    assert torch.equal(again.centres, ctx.centres) and torch.equal(again.start, ctx.start)


def test_the_judge_checks_between_waypoints():
    """A path whose waypoints are clear but whose segment sweeps a link through a disc is invalid."""
    ctx = make_contexts([7], 2, G)
    path = ctx.straight()[:, [0, -1]]                             # two waypoints: the straight line, unsampled
    assert not judge(path, ctx, G)["valid"][0]
    assert densify(path, G.substeps).shape[1] == G.substeps + 1


def test_energy_descends_under_the_lemmas_step_size_and_the_planner_finds_valid_modes():
    ctx = make_contexts(range(8), 2, G)
    e = ArmEnergy(G, EnergyConfig())
    s0 = torch.zeros(8, (G.waypoints - 2) * 3, dtype=torch.float64) + 0.3
    s, stats = settle(s0, ctx, e, steps=60, lr=0.02, line_search=True)
    assert (e(s, ctx) <= e(s0, ctx)).all()                        # Armijo steps never go up
    out = plan(ctx, G, EnergyConfig(), PlannerConfig(starts=8), np.random.default_rng(0))
    assert out["n_demos"].sum() > 0
    paths = ctx[out["context"]].path(out["states"].double())
    assert judge(paths, ctx[out["context"]], G)["valid"].all()     # every demonstration passes the judge
    for c in out["context"].unique():                            # one demonstration per mode code per context
        codes = out["code"][out["context"] == c]
        assert len(codes.unique()) == len(codes)


def test_the_critic_only_ever_repels_a_disc():
    """Each pair potential is positive: adding a disc never lowers the learned energy, at any K."""
    task = ArmTask()
    torch.manual_seed(0)
    critic = DiscCritic(**task.model_kwargs()).double()
    ctx = make_contexts(range(6), 4, G)
    fewer = ctx.__class__(**{**{f: getattr(ctx, f) for f in ("seeds", "start", "goal", "centres", "radii")},
                             "mask": ctx.mask & (torch.arange(G.k_max) < 2)}, waypoints=G.waypoints)
    s = 0.2 * torch.randn(6, task.space.dim, dtype=torch.float64)
    assert (critic(s, ctx) >= critic(s, fewer) - 1e-9).all()
    assert (critic.obstacle_energy(ctx.path(s), ctx.features()) >= 0).all()


def test_a_wrong_arm_critic_config_is_refused():
    kw = ArmTask().model_kwargs()
    with pytest.raises(ConfigError, match="features.links"):
        DiscCritic(space=kw["space"], features={**kw["features"], "links": [1.0]})


TINY = ["experiment=arm", "task.k_max=3", "task.train_ks=[2]", "eval.ks=[2,3]", "eval.n=4", "sensitivity_k=2",
        "task.data.contexts=12", "task.data.heldout=4", "task.planner.starts=4", "task.planner.operator.steps=50",
        "models.ddpm_set.model.diffusion_steps=50", "methods.sample-ibc.langevin_steps=3",
        "methods.sample-ibc.samples=8",
        "models.ibc_set.model.negatives=8", "models.comp_critic.mining.every=5", "models.comp_critic.mining.contexts=4",
        "sweep_contexts=3", "alignment_contexts=2", "alignment_steps=5", "steps_sweep=[5]", "operator.steps=10",
        "methods.settle-mdn16-comp-tol.operator.steps=10", "methods.settle-mse-comp-tol.operator.steps=10",
        "progress=false", "tensorboard=false", "train_workers=1", "figures.formats=[png]",
        *[f"models.{m}.trainer.{k}" for m in ("mse_set", "mdn_set", "ddpm_set", "flow_set", "ibc_set", "comp_critic")
          for k in ("steps=10", "tensorboard=false")]]


def test_the_arm_experiment_runs_every_model_family_and_kind_of_method(tmp_path):
    cfg = compose("eval", [*TINY, f"task.data.cache_dir={tmp_path / 'cache'}"])
    metrics = evaluate(cfg, tmp_path / "run")
    saved = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert set(saved["training"]) == {"mse_set", "mdn_set", "ddpm_set", "flow_set", "ibc_set", "comp_critic"}
    for k in ("2", "3"):
        row = saved["per_k"][k]
        assert 1 <= row["contexts"] <= row["drawn"] == 4
        assert set(row["methods"]) == set(cfg.run)
        for name, r in row["methods"].items():
            assert r["n"] == row["contexts"] and 0 <= r["valid"] <= r["n"], name
        assert row["methods"]["settle-mdn16-comp-tol"]["multistart"]["oracle_success"] >= \
            row["methods"]["settle-mdn16-comp-tol"]["success"]
    assert {"sensitivity", "compute_sweep", "success_vs_steps", "alignment"} <= set(saved)
    assert (tmp_path / "run" / "figures" / "examples.png").exists() and metrics["headline"].startswith("K = 3")
    again = evaluate(cfg, tmp_path / "again")                    # same config and seed: the same numbers
    assert untimed(again["per_k"]) == untimed(metrics["per_k"])


def untimed(d):
    """``d`` without its wall times (the one thing two runs of one config may differ in)."""
    if isinstance(d, dict):
        return {k: untimed(v) for k, v in d.items() if k != "timing"}
    return [untimed(v) for v in d] if isinstance(d, list) else d
