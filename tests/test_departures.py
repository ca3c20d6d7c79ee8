"""The switches that restore the paper's form where the released code (or our learned setup) departs from it.

For each switch: its default gives bit-for-bit what setting today's behaviour explicitly gives, and the
paper's mode does what it says on a tiny case. The measured effect of each is in the README ("Where we
differ") and in the affected experiment's ``metrics.json`` ``notes``.
"""
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from settling.energies.base import ProposalAnchor
from settling.errors import ConfigError
from settling.methods.settling import OperatorConfig, Settling
from settling.tasks.geometric import NOMINAL_CENTRES, GeometricTask, custom_contexts, make_contexts


def _paper_settling(**operator) -> Settling:
    op = replace(OperatorConfig(), **operator)
    task = GeometricTask("spline")
    return Settling(task.space, task.mean_proposal(), task.analytic_energy(op), op)


def _jittered(n=12):
    return make_contexts(range(n), 0.08)


def _nominal():
    return custom_contexts([NOMINAL_CENTRES], seeds=[3])


# --- defaults are today's behaviour, bit for bit -------------------------------------------------------
@pytest.mark.parametrize("explicit", [dict(tie_break_where="all"), dict(clip=2.0), dict(anchor_to="init"),
                                      dict(lam_anchor=0.05), dict(tie_break_tol=1e-6)])
def test_operator_defaults_equal_todays_behaviour_set_explicitly(explicit):
    assert all(getattr(OperatorConfig(), k) == v for k, v in explicit.items())
    ctx = _jittered()
    a, b = _paper_settling()(ctx), _paper_settling(**explicit)(ctx)
    assert torch.equal(a.info["state"], b.info["state"]) and torch.equal(a.paths, b.paths)
    assert "tie_broken" not in a.info      # the default never runs the saddle test


# --- tie_break_where='symmetric': epsilon only where the proposal is a stationary point -----------------
def test_symmetric_tie_break_skips_asymmetric_contexts():
    ctx = _jittered()
    sym = _paper_settling(tie_break_where="symmetric")(ctx)
    assert not sym.info["tie_broken"].any()                                # every jittered context is asymmetric
    proposal = GeometricTask("spline").mean_proposal()(ctx).to(torch.float64)
    assert torch.equal(sym.info["init"], proposal)                         # it starts at pi(c) exactly
    no_eps = _paper_settling(sigma=0.0)(ctx)                               # the same as drawing no tie-break at all
    assert torch.equal(sym.info["state"], no_eps.info["state"])
    # ... and it is not the default's result: the tie-break changes where those contexts settle.
    assert not torch.equal(sym.info["state"], _paper_settling()(ctx).info["state"])


def test_symmetric_tie_break_still_breaks_the_exact_saddle():
    ctx = _nominal()
    sym = _paper_settling(tie_break_where="symmetric")(ctx)
    assert sym.info["tie_broken"].tolist() == [True]
    every = _paper_settling()(ctx)
    assert torch.equal(sym.info["init"], every.info["init"]) and torch.equal(sym.info["state"], every.info["state"])
    assert sym.info["state"].abs().max() > 0.3                             # it left the saddle (the branch is ~0.7 high)
    # Without any tie-break the saddle holds: the state never moves (the paper's Evidence IV ablation).
    assert _paper_settling(sigma=0.0)(ctx).info["state"].abs().max() == 0


def test_symmetric_with_infinite_tolerance_is_the_released_rule():
    ctx = _jittered()
    a = _paper_settling()(ctx)
    b = _paper_settling(tie_break_where="symmetric", tie_break_tol=float("inf"))(ctx)
    assert b.info["tie_broken"].all() and torch.equal(a.info["state"], b.info["state"])


class _Quadratic(torch.nn.Module):
    """E = |s - t_b|^2 with a fixed (B, D) target; ``forward`` only, so its gradient comes from autograd."""

    def __init__(self, target):
        super().__init__()
        self.target = target

    def forward(self, s, context):
        return (s - self.target).pow(2).sum(1)


def test_symmetric_test_uses_the_gradient_of_any_energy():
    """Stationary at the proposal 0 only where t_b = 0 (up to the tolerance)."""
    task = GeometricTask("spline")
    ctx = _jittered(4)
    target = torch.zeros(4, task.space.dim, dtype=torch.float64)
    target[1, 2], target[3, 4] = 0.3, 1e-9                                  # |grad| = 0.6 and 2e-9
    op = replace(OperatorConfig(), tie_break_where="symmetric", steps=3)

    def run(**changes):
        return Settling(task.space, task.mean_proposal(), _Quadratic(target), replace(op, **changes))(ctx)

    out = run()
    assert out.info["tie_broken"].tolist() == [True, False, True, True]
    assert run(tie_break_tol=1e-12).info["tie_broken"].tolist() == [True, False, True, False]
    # The contexts that got no tie-break start at the proposal; the others start where the default starts.
    default = run(tie_break_where="all")
    assert torch.equal(out.info["init"][[0, 2, 3]], default.info["init"][[0, 2, 3]])
    assert torch.equal(out.info["init"][1], torch.zeros(task.space.dim, dtype=torch.float64))
    assert not torch.equal(default.info["init"][1], out.info["init"][1])


def test_bad_tie_break_where_names_the_key():
    with pytest.raises(ConfigError, match="operator.tie_break_where"):
        _paper_settling(tie_break_where="sometimes")
    with pytest.raises(ConfigError, match="operator.tie_break_tol"):
        _paper_settling(tie_break_where="symmetric", tie_break_tol=-1.0)


# --- the existing switches do what they say -------------------------------------------------------------
def test_clip_null_applies_the_raw_gradient():
    seen = []
    op = replace(OperatorConfig(), clip=None, steps=5)
    task = GeometricTask("spline")
    m = Settling(task.space, task.mean_proposal(), task.analytic_energy(op), op,
                 step_hook=lambda k, s, g, applied, c: seen.append((g.clone(), applied.clone())))
    m(_jittered(4))
    assert all(torch.equal(g, a) for g, a in seen)
    assert max(float(g.norm(dim=1).max()) for g, _ in seen) > 2.0        # the default clip would have acted


def test_anchor_to_proposal_anchors_to_pi_not_to_the_tie_broken_start():
    ctx = _jittered(4)
    out = _paper_settling(anchor_to="proposal")(ctx)
    proposal = GeometricTask("spline").mean_proposal()(ctx).to(torch.float64)
    assert torch.equal(out.info["context"].anchor, proposal)
    assert torch.equal(_paper_settling()(ctx).info["context"].anchor, out.info["init"])
    assert not torch.equal(out.info["init"], proposal)


def test_lam_anchor_adds_the_anchor_term_and_zero_drops_it():
    assert not any(isinstance(t, ProposalAnchor) for t in _paper_settling(lam_anchor=0.0).energy.terms)
    anchors = [t for t in _paper_settling(lam_anchor=0.05).energy.terms if isinstance(t, ProposalAnchor)]
    assert len(anchors) == 1 and anchors[0].weight == 0.05


def test_truly_plain_margin_loss_is_the_mean_hinge():
    from settling.learning.losses import CriticLossConfig, regularised_margin_loss
    from settling.learning.models import MLPCritic
    torch.manual_seed(0)
    model = MLPCritic(hidden=16, depth=2)
    D = model.state_dim
    sp, sn = torch.randn(8, D), torch.randn(8, D)
    feats = torch.randn(8, model.hparams["n_features"])
    plain = CriticLossConfig(energy_reg=0.0, grad_reg=0.0)
    loss, hinge, ep, en = regularised_margin_loss(model, sp.clone(), sn, feats, plain)
    assert torch.equal(loss, torch.relu(ep - en + plain.margin).mean())
    default, _, _, _ = regularised_margin_loss(model, sp.clone(), sn, feats, CriticLossConfig())
    assert not torch.equal(default, loss)                                  # energy_reg and grad_reg both add


# --- slalom critic: negatives='quality' (default) vs the paper's 'invalid_only' ------------------------
TINY = ["experiment=slalom", "slalom.task.k_max=3", "slalom.ks=[2,3]", "slalom.train_ks=[2,3]", "slalom.sensitivity_k=3",
        "slalom.train_contexts=16", "slalom.heldout_contexts=4", "slalom.planner.steps=60", "slalom.progress=false",
        "slalom.train_tensorboard=false", "slalom.models.critic.candidates_per_context=32"]


@pytest.fixture(scope="module")
def tiny_slalom(tmp_path_factory):
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from settling.config import CONFIG_DIR, register_configs
    from settling.slalom.data import training_set
    register_configs()
    GlobalHydra.instance().clear()
    cache = tmp_path_factory.mktemp("cache")
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="eval", overrides=TINY + [f"slalom.cache_dir={cache}"])
    GlobalHydra.instance().clear()
    data, _ = training_set(cfg.slalom, progress=False)
    return cfg, data


def _pairs(cfg, data, **critic):
    from omegaconf import OmegaConf

    from settling.slalom.train import Split, critic_pairs
    s = cfg.slalom.copy()
    for k, v in critic.items():
        OmegaConf.update(s, f"models.critic.{k}", v)
    return critic_pairs(Split(data, "train"), s, np.random.default_rng(5), s.models.critic), s


def test_quality_negatives_default_is_bit_identical(tiny_slalom):
    cfg, data = tiny_slalom
    assert cfg.slalom.models.critic.negatives == "quality"
    a, _ = _pairs(cfg, data)
    b, _ = _pairs(cfg, data, negatives="quality")
    for key in ("features", "contexts", "positives", "negatives"):
        assert torch.equal(a[key], b[key])


def _negative_validity(pairs, data, s):
    """(C, Q) bool: which negatives pass the validity rule in their own context."""
    from settling.slalom.train import Split
    from settling.tasks.slalom import is_valid, task_space
    split = Split(data, "train")
    space = task_space(s.task)
    C, Q, D = pairs["negatives"].shape
    ctx = split.ctx[pairs["contexts"].repeat_interleave(Q)]
    wp = space.decode(pairs["negatives"].double().reshape(C * Q, D))
    return is_valid(wp, ctx, s.task.clearance).reshape(C, Q)


def test_invalid_only_negatives_all_fail_the_validity_rule(tiny_slalom):
    cfg, data = tiny_slalom
    quality, s = _pairs(cfg, data)
    paper, _ = _pairs(cfg, data, negatives="invalid_only")
    assert not _negative_validity(paper, data, s).any()           # s- not in V(c), every one
    assert _negative_validity(quality, data, s).any()             # the default also uses valid-but-long negatives


def test_bad_negatives_value_names_the_key(tiny_slalom):
    cfg, data = tiny_slalom
    with pytest.raises(ConfigError, match="negatives"):
        _pairs(cfg, data, negatives="some")


@pytest.mark.parametrize("mode,expect_all", [("quality", True), ("invalid_only", False)])
def test_mining_counts_long_valid_paths_only_in_quality_mode(tiny_slalom, tmp_path, mode, expect_all):
    """A stub settler that always returns a valid detour far above every obstacle (about twice the
    shortest length): 'quality' mines every one as a negative, 'invalid_only' none."""
    from omegaconf import OmegaConf

    from settling.slalom.train import Split, train_critic
    from settling.tasks.slalom import is_valid, path_length, task_space
    cfg, data = tiny_slalom
    s = cfg.slalom.copy()
    for k, v in dict(negatives=mode, steps=2, hard_every=1, hard_contexts=6, batch_size=16, hidden=16).items():
        OmegaConf.update(s, f"models.critic.{k}", v)
    space = task_space(s.task)
    x = torch.linspace(-1, 1, s.task.n_waypoints, dtype=torch.float64)
    detour = torch.stack((x, 0.9 * (1 - x.pow(8))), -1)
    tr = Split(data, "train")

    def settler(critic):
        def run(ctx, gen):
            wp = detour.expand(len(ctx), -1, -1)
            return SimpleNamespace(info={"state": space.encode(wp)})
        return run

    one = tr.ctx[torch.arange(len(tr.ctx))]
    wp = space.decode(space.encode(detour.expand(len(one), -1, -1)))
    assert is_valid(wp, one, s.task.clearance).all()                          # the stub's paths are valid ...
    assert (path_length(wp) > s.models.critic.positive_length_ratio * tr.shortest).all()   # ... and long
    _, result = train_critic("critic", s, data, tmp_path / mode, settler=settler)
    mined = result["heldout"]["last_mined_bad"]
    assert (mined == 6) if expect_all else (mined == 0)
