"""The flow-matching policy: its loss is the rectified-flow regression, its sampler integrates the learned
velocity with one network evaluation per Euler step, and trained on the paper's two-mode demonstrations
its draws land on the modes (both of them), not on their mean. One Euler step is the exception, by a
closed form: at t = 0 the optimal velocity is v*(x, 0) = E[x1] - x (x1 is independent of the noise x0),
so x0 + v*(x0, 0) = E[x1] for every start: the one-step flow returns the conditional mean."""
import torch

from settling.learning.loop import TrainerConfig
from settling.learning.train import ModelSpec, train_model
from settling.methods.samplers import Sample
from settling.tasks.geometric.core import designated_modes
from settling.tasks.geometric.data import DataConfig
from settling.tasks.geometric.task import GeometricConfig, GeometricTask

QUIET = dict(progress=False, tensorboard=False)


def test_loss_is_the_straight_path_velocity_regression():
    task = GeometricTask()
    spec = {"_target_": "settling.models.flow.FlowMatching", "hidden": 8, "depth": 1}
    from hydra.utils import instantiate
    model = instantiate({**spec, **task.model_kwargs()})
    feats, x1 = torch.randn(5, 2), torch.randn(5, model.n_free)
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    x0, t = torch.randn(x1.shape, generator=g2), torch.rand(5, generator=g2)   # the loss's own draws, in order
    xt = (1 - t[:, None]) * x0 + t[:, None] * x1
    expected = (model.velocity(xt, t, model.encode(feats)) - (x1 - x0)).pow(2).sum(1).mean()
    assert torch.allclose(model.fm_loss(feats, x1, g1), expected)


def test_sampler_counts_one_evaluation_per_euler_step(monkeypatch):
    from hydra.utils import instantiate
    task = GeometricTask()
    model = instantiate({"_target_": "settling.models.flow.FlowMatching", "hidden": 8, "depth": 1,
                         **task.model_kwargs()})
    calls = []
    real = model.velocity
    monkeypatch.setattr(model, "velocity", lambda *a: calls.append(1) or real(*a))
    ctx = task.contexts(range(4))
    out = Sample(task.space, model, steps=7)(ctx, torch.Generator().manual_seed(0))
    assert out.net_evals == 7 and len(calls) == 7 and out.paths.shape == (4, 40, 2)


def test_trained_flow_draws_both_modes_and_not_their_mean(tmp_path):
    torch.set_num_threads(1)
    task = GeometricTask(GeometricConfig(data=DataConfig(n_contexts=200, heldout_contexts=20,
                                                         cache_dir=str(tmp_path / "cache"))))
    spec = ModelSpec(model={"_target_": "settling.models.flow.FlowMatching", "hidden": 64, "depth": 2},
                     trainer=TrainerConfig(steps=1500, **QUIET))
    model, _ = train_model("flow", spec, task, tmp_path / "run", seed=0)
    ctx = task.contexts(range(200))
    y = Sample(task.space, model, steps=10)(ctx, torch.Generator().manual_seed(0)).paths[:, 20, 1]   # the middle
    upper, lower = designated_modes()
    top, bottom = float(upper[20, 1]), float(lower[20, 1])          # +-0.72 x the bump at x = 0
    near = (y - top).abs().lt(0.2) | (y - bottom).abs().lt(0.2)
    assert near.double().mean() > 0.9                               # on a mode ...
    assert 0.2 < (y > 0).double().mean() < 0.8                      # ... and both modes drawn
    one = Sample(task.space, model, steps=1)(ctx, torch.Generator().manual_seed(0)).paths[:, 20, 1]
    assert one.abs().lt(0.2).double().mean() > 0.8                  # one step: the mean (y = 0), for most starts
