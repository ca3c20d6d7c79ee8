"""The switches that restore the paper's form where the released code (or our learned setup) departs from it.

For each switch: its default gives bit-for-bit what setting today's behaviour explicitly gives, and the
paper's mode does what it says on a tiny case. The measured effect of each is in docs/departures.md and in
the affected experiment's ``metrics.json`` ``notes``.
"""
from dataclasses import replace

import numpy as np
import pytest
import torch

from settling.config import build
from settling.energies.base import ProposalAnchor
from settling.errors import ConfigError
from settling.methods.settling import Settling
from settling.operator import OperatorConfig
from settling.tasks.geometric.core import NOMINAL_CENTRES, custom_contexts, make_contexts
from settling.tasks.geometric.task import GeometricConfig, GeometricTask


def _paper_settling(**operator) -> Settling:
    op = replace(OperatorConfig(), **operator)
    task = GeometricTask(GeometricConfig(state="spline"))
    return Settling(task.space, task.mean_proposal(), task.analytic_energy(), op)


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
    proposal = GeometricTask(GeometricConfig(state="spline")).mean_proposal()(ctx).to(torch.float64)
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
    task = GeometricTask(GeometricConfig(state="spline"))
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
    # OperatorConfig checks itself and names the field; building it from a config names the full key.
    with pytest.raises(ConfigError, match="tie_break_where"):
        _paper_settling(tie_break_where="sometimes")
    with pytest.raises(ConfigError, match="tie_break_tol"):
        _paper_settling(tie_break_where="symmetric", tie_break_tol=-1.0)
    with pytest.raises(ConfigError, match="operator.tie_break_where"):
        build(OperatorConfig, {"tie_break_where": "sometimes"}, "operator")
    with pytest.raises(ConfigError, match="operator.tie_break_tol"):
        build(OperatorConfig, {"tie_break_where": "symmetric", "tie_break_tol": -1.0}, "operator")


# --- the existing switches do what they say -------------------------------------------------------------
def test_clip_null_applies_the_raw_gradient():
    seen = []
    op = replace(OperatorConfig(), clip=None, steps=5)
    task = GeometricTask(GeometricConfig(state="spline"))
    m = Settling(task.space, task.mean_proposal(), task.analytic_energy(), op,
                 step_hook=lambda k, s, g, applied, c: seen.append((g.clone(), applied.clone())))
    m(_jittered(4))
    assert all(torch.equal(g, a) for g, a in seen)
    assert max(float(g.norm(dim=1).max()) for g, _ in seen) > 2.0        # the default clip would have acted


def test_anchor_to_proposal_anchors_to_pi_not_to_the_tie_broken_start():
    ctx = _jittered(4)
    out = _paper_settling(anchor_to="proposal")(ctx)
    proposal = GeometricTask(GeometricConfig(state="spline")).mean_proposal()(ctx).to(torch.float64)
    assert torch.equal(out.info["context"].anchor, proposal)
    assert torch.equal(_paper_settling()(ctx).info["context"].anchor, out.info["init"])
    assert not torch.equal(out.info["init"], proposal)


def test_lam_anchor_adds_the_anchor_term_and_zero_drops_it():
    assert not any(isinstance(t, ProposalAnchor) for t in _paper_settling(lam_anchor=0.0).energy.terms)
    anchors = [t for t in _paper_settling(lam_anchor=0.05).energy.terms if isinstance(t, ProposalAnchor)]
    assert len(anchors) == 1 and anchors[0].weight == 0.05


def test_truly_plain_margin_loss_is_the_mean_hinge():
    from settling.models.critic import MLPCritic
    from settling.tasks.base import Batch
    kw = GeometricTask().model_kwargs()

    def critic(**loss):
        torch.manual_seed(0)                      # the same weights for both losses
        return MLPCritic(**kw, hidden=16, depth=2, **loss)

    model = critic(energy_reg=0.0, grad_reg=0.0)
    D = model.state_dim
    gen = torch.Generator().manual_seed(1)
    sp, sn = torch.randn(8, D, generator=gen), torch.randn(8, D, generator=gen)
    feats = torch.randn(8, kw["features"]["dim"], generator=gen)
    loss, logs = model.loss(Batch(feats, positives=sp.clone(), negatives=sn), torch.Generator())
    ep, en = logs["energies/positives"], logs["energies/negatives"]
    assert torch.equal(loss, torch.relu(ep - en + model.margin).mean())
    default, _ = critic().loss(Batch(feats, positives=sp.clone(), negatives=sn), torch.Generator())
    assert not torch.equal(default, loss)                                  # energy_reg and grad_reg both add


# --- slalom critic: negatives='quality' (default) vs the paper's 'invalid_only' ------------------------
TINY = ["experiment=slalom_full", "task.k_max=3", "eval.ks=[2,3]", "task.train_ks=[2,3]", "sensitivity_k=3",
        "task.data.contexts=16", "task.data.heldout=4", "task.planner.operator.steps=60", "progress=false",
        "models.critic.trainer.tensorboard=false", "task.pairs.candidates_per_context=32"]


@pytest.fixture(scope="module")
def tiny_slalom(tmp_path_factory):
    from helpers import compose

    from settling.experiments.evaluator import typed
    from settling.tasks.slalom.task import SlalomTask
    cache = tmp_path_factory.mktemp("cache")
    cfg = typed(compose("eval", TINY + [f"task.data.cache_dir={cache}"]))
    data, _ = SlalomTask(cfg.task, progress=False).training_set()
    return cfg, data


def _pairs(cfg, data, **pairs):
    from settling.tasks.slalom.data import Split
    from settling.tasks.slalom.pairs import critic_pairs
    t = replace(cfg.task, pairs=replace(cfg.task.pairs, **pairs))
    return critic_pairs(Split(data, "train"), t, np.random.default_rng(5), t.pairs, t.planner.init_offset), t


def test_quality_negatives_default_is_bit_identical(tiny_slalom):
    cfg, data = tiny_slalom
    assert cfg.task.pairs.negatives == "quality"
    a, _ = _pairs(cfg, data)
    b, _ = _pairs(cfg, data, negatives="quality")
    for key in ("features", "positives", "negatives"):
        assert torch.equal(getattr(a, key), getattr(b, key))
    assert torch.equal(a.contexts.seeds, b.contexts.seeds) and torch.equal(a.contexts.centres, b.contexts.centres)


def _negative_validity(pairs, t):
    """(C, Q) bool: which negatives pass the validity rule in their own context."""
    from settling.tasks.slalom.core import is_valid, task_space
    space = task_space(t)
    C, Q, D = pairs.negatives.shape
    ctx = pairs.contexts[torch.arange(C).repeat_interleave(Q)]
    wp = space.decode(pairs.negatives.double().reshape(C * Q, D))
    return is_valid(wp, ctx, t.clearance).reshape(C, Q)


def test_invalid_only_negatives_all_fail_the_validity_rule(tiny_slalom):
    cfg, data = tiny_slalom
    quality, t = _pairs(cfg, data)
    paper, _ = _pairs(cfg, data, negatives="invalid_only")
    assert not _negative_validity(paper, t).any()                 # s- not in V(c), every one
    assert _negative_validity(quality, t).any()                   # the default also uses valid-but-long negatives


def test_bad_negatives_value_names_the_key(tiny_slalom):
    cfg, data = tiny_slalom
    with pytest.raises(ConfigError, match="negatives"):
        _pairs(cfg, data, negatives="some")


@pytest.mark.parametrize("mode,expect_all", [("quality", True), ("invalid_only", False)])
def test_mining_counts_long_valid_paths_only_in_quality_mode(tiny_slalom, tmp_path, mode, expect_all):
    """A stub settler that always returns a valid detour far above every obstacle (about twice the
    shortest length): 'quality' mines every one as a negative, 'invalid_only' none."""
    from settling.learning.train import train_model
    from settling.tasks.base import MiningConfig
    from settling.tasks.paths import path_length
    from settling.tasks.slalom.core import is_valid
    from settling.tasks.slalom.data import Split
    from settling.tasks.slalom.task import SlalomTask
    cfg, data = tiny_slalom
    t = replace(cfg.task, pairs=replace(cfg.task.pairs, negatives=mode))
    task = SlalomTask(t, progress=False)
    space = task.space
    critic = cfg.models["critic"]
    spec = replace(critic, model={**critic.model, "hidden": 16},
                   trainer=replace(critic.trainer, steps=2, batch_size=16, progress=False, tensorboard=False),
                   mining=MiningConfig(method="stub", every=1, contexts=6))
    x = torch.linspace(-1, 1, t.n_waypoints, dtype=torch.float64)
    detour = torch.stack((x, 0.9 * (1 - x.pow(8))), -1)
    tr = Split(data, "train")

    def miner(model):
        """What ``Components.miner`` builds, with the stub in place of the mining method: the settled
        states, and which of them the task's rule calls bad."""
        def mine(ctx, gen):
            states = space.encode(detour.expand(len(ctx), -1, -1))
            return states, task.mined_bad(states, ctx)
        return mine

    one = tr.ctx[torch.arange(len(tr.ctx))]
    wp = space.decode(space.encode(detour.expand(len(one), -1, -1)))
    assert is_valid(wp, one, t.clearance).all()                               # the stub's paths are valid ...
    assert (path_length(wp) > t.pairs.positive_length_ratio * tr.shortest).all()   # ... and long
    _, result = train_model("critic", spec, task, tmp_path / mode, seed=cfg.train_seed, miner=miner)
    mined = result["heldout"]["last_mined_bad"]
    assert (mined == 6) if expect_all else (mined == 0)
