"""The strongest peers: potential-based diffusion (eps is the gradient of a per-obstacle sum of
potentials) and DDPM sampling guided by a learned energy's gradient in its last steps."""
import pytest
import torch

from settling.methods.samplers import GuidedSample, Sample
from settling.models.ddpm import DDPM
from settling.models.potential import PotentialDiffusion
from settling.tasks.slalom.task import SlalomConfig, SlalomTask

TASK = SlalomTask(SlalomConfig(k_max=4, train_ks=[2, 3]))


def _ctx(seeds=(0, 1, 2), k=3):
    return TASK.contexts(list(seeds), k)


def _potential(**kw):
    torch.manual_seed(0)
    return PotentialDiffusion(**TASK.model_kwargs(), diffusion_steps=20, hidden=16, depth=2, prior_hidden=16, **kw)


def test_potential_eps_is_the_gradient_of_its_energy():
    m = _potential().double()
    ctx = _ctx()
    h = m.feats(ctx).double()
    z = torch.randn(len(ctx), m.n_free, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    t = torch.full((len(ctx),), 7, dtype=torch.long)
    eps = m.eps(z, t, h)
    i, step = 3, 1e-6
    dz = torch.zeros_like(z)
    dz[:, i] = step
    fd = (m.energy(z + dz, t, h) - m.energy(z - dz, t, h)) / (2 * step)
    assert torch.allclose(eps[:, i], fd, atol=1e-7)


def test_potential_energy_is_a_sum_over_obstacles_in_any_order():
    m = _potential().double()
    ctx = _ctx(k=3)
    tok = m.feats(ctx).double().reshape(len(ctx), -1, 4)
    z = torch.randn(len(ctx), m.n_free, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    t = torch.full((len(ctx),), 5, dtype=torch.long)
    full = m.energy(z, t, tok.flatten(1))
    assert torch.allclose(full, m.energy(z, t, tok.flip(1).flatten(1)))                  # permutation-invariant
    padded = torch.cat((tok, torch.zeros_like(tok[:, :1])), 1)                           # a masked slot: no effect
    assert torch.allclose(full, m.energy(z, t, padded.flatten(1)))
    prior = m.energy(z, t, torch.zeros_like(tok[:, :1]).flatten(1))                      # no obstacle: the prior
    singles = [m.energy(z, t, tok[:, k:k + 1].flatten(1)) - prior for k in range(3)]
    assert torch.allclose(full, prior + sum(singles))


class _Bowl(torch.nn.Module):
    """E(s) = |s - target|^2 / 2 on the free coordinates."""

    def __init__(self, target):
        super().__init__()
        self.target = target

    def forward(self, state, context):
        return 0.5 * (state - self.target).pow(2).sum(1)


def test_guidance_off_is_the_plain_sampler_and_on_moves_downhill():
    torch.manual_seed(0)
    ddpm = DDPM(**TASK.model_kwargs(), diffusion_steps=20, hidden=16, depth=2, encoder="set").eval()
    ctx = _ctx(seeds=range(16))
    target = torch.zeros(TASK.space.dim, dtype=torch.float64)
    plain = Sample(TASK.space, ddpm, steps=10)(ctx, torch.Generator().manual_seed(3))
    off = GuidedSample(TASK.space, ddpm, _Bowl(target), guide_scale=0.0, guide_last=5, steps=10)(
        ctx, torch.Generator().manual_seed(3))
    assert torch.equal(plain.paths, off.paths)
    assert off.net_evals == plain.net_evals + 5 and off.grad_evals == 5
    # guide_scale x beta x L < 1 here (L = 1 in z: the untrained normaliser is the identity): each guided step descends
    on = GuidedSample(TASK.space, ddpm, _Bowl(target), guide_scale=0.5, guide_last=5, steps=10)(
        ctx, torch.Generator().manual_seed(3))
    e = lambda out: _Bowl(target)(out.info["state"], ctx)                               # noqa: E731
    assert float(e(on).mean()) < float(e(plain).mean())


def test_guided_sample_refuses_a_model_that_is_not_a_ddpm():
    from settling.errors import ConfigError
    from settling.models.flow import FlowMatching
    flow = FlowMatching(**TASK.model_kwargs(), hidden=8, depth=1)
    with pytest.raises(ConfigError, match="needs a DDPM"):
        GuidedSample(TASK.space, flow, _Bowl(torch.zeros(TASK.space.dim)), steps=4)


def test_both_peers_train_and_run_through_the_slalom_experiment(compose_cfg, tmp_path):
    from test_slalom_robustness import TINY

    from settling.experiments.evaluator import evaluate
    extra = [f"models.{m}.trainer.{k}" for m in ("potential_set", "ddpm_set") for k in ("steps=10", "tensorboard=false")]
    cfg = compose_cfg("eval", [*TINY, f"task.data.cache_dir={tmp_path / 'cache'}",
                               "run=[sample-potential,sample-ddpm-guided-comp]",
                               "models.potential_set.model.diffusion_steps=20", "models.ddpm_set.model.diffusion_steps=20",
                               "methods.sample-potential.steps=10", "methods.sample-ddpm-guided-comp.steps=10",
                               "methods.sample-ddpm-guided-comp.guide_last=5", *extra])     # 5 of its 10 steps guided
    m = evaluate(cfg, tmp_path / "run")
    rows = next(iter(m["per_k"].values()))["methods"]
    assert rows["sample-potential"]["net_evals_per_context"] == 10
    guided = rows["sample-ddpm-guided-comp"]
    assert guided["grad_evals_per_context"] == 5 and guided["net_evals_per_context"] == 15
    assert set(m["training"]) == {"potential_set", "ddpm_set", "comp_critic", "mdn_set"}


def _ibc(**kw):
    from settling.models.ibc import IBCEnergy
    torch.manual_seed(0)
    return IBCEnergy(**TASK.model_kwargs(), hidden=8, depth=1, encoder="set", **kw)


def test_ibc_released_langevin_step_is_clipped_and_polynomial():
    """With no noise, each step is z - clip(step_t 0.5 dE/dz, +-0.1 x half the box), step_t = 1e-1 -> 1e-5."""
    m = _ibc(langevin="ibc")
    m.lo.fill_(-3.0)
    m.hi.fill_(3.0)
    bowl = lambda z, feats: 50.0 * z.pow(2).sum(-1)                          # noqa: E731  dE/dz = 100 z
    m.energy = bowl
    z0 = torch.full((2, 1, m.n_free), 2.0)
    z1 = m.langevin(z0, None, steps=1, step_size=None, noise=0.0, generator=torch.Generator())
    assert torch.allclose(z1, z0 - 0.3)                     # 0.1 x 0.5 x 100 x 2 = 10, clipped to 0.1 x 3
    small = torch.full((2, 1, m.n_free), 1e-3)
    z3 = m.langevin(small, None, steps=3, step_size=None, noise=0.0, generator=torch.Generator())
    expect = small.clone()
    for i in range(3):
        step = (1e-1 - 1e-5) * (1 - i / 2) ** 2 + 1e-5
        expect = expect - step * 0.5 * 100 * expect
    assert torch.allclose(z3, expect)


def test_ibc_gradient_penalty_is_zero_below_its_margin_and_counted_above():
    from types import SimpleNamespace
    m = _ibc(grad_margin=1e6, negatives=4, langevin_fraction=0.0)
    ctx = _ctx(seeds=range(8))
    states = torch.randn(8, TASK.space.dim, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    m.set_normaliser(states)
    batch = SimpleNamespace(features=ctx.features().float(), states=states)
    loss_far, logs_far = m.loss(batch, torch.Generator().manual_seed(1))
    assert logs_far["grad_penalty"] == 0.0
    m.grad_margin = 0.0                                      # every counter-example's |dE/dz|_inf is above 0
    loss, logs = m.loss(batch, torch.Generator().manual_seed(1))
    assert logs["grad_penalty"] > 0
    assert float(loss.detach()) == pytest.approx(float(loss_far.detach()) + logs["grad_penalty"], rel=1e-5)


def test_denoising_diagnosis_traces_each_chain(compose_cfg, tmp_path):
    from test_slalom_robustness import TINY

    from settling.experiments.evaluator import evaluate
    cfg = compose_cfg("eval", [*TINY, f"task.data.cache_dir={tmp_path / 'cache'}", "run=[sample-ddpm]",
                               "models.ddpm_set.model.diffusion_steps=20", "models.ddpm_set.trainer.steps=10",
                               "models.ddpm_set.trainer.tensorboard=false", "methods.sample-ddpm.steps=10",
                               "denoising_diagnosis=[sample-ddpm]", "denoising_steps=[5,20,50]"])
    d = evaluate(cfg, tmp_path / "run")["denoising"]["sample-ddpm"]
    assert set(d["trace"]) == {"5", "20"}                                  # 50 > the model's 20 diffusion steps
    for n, rows in d["trace"].items():
        assert len(rows) == int(n) + 1 and rows[0]["t"] == 20 and rows[-1]["t"] == 0
        assert rows[-1]["x0_hat_success"] == rows[-1]["z_t_success"]     # at t = 0 both are the sample
    assert len(d["eps_mse_by_t"]) == 10 and d["eps_mse_by_t"][-1]["t_to"] == 20
    with pytest.raises(Exception, match="denoising_diagnosis"):
        evaluate(compose_cfg("eval", [*TINY, "run=[sample-ddpm]", "denoising_diagnosis=[predict-mse]"]), tmp_path / "bad")
