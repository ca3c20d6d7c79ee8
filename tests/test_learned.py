"""The learned proposal and critic: data labels, training, checkpoints, resume, and the learned experiment.

Every expected value is independent of the code under test: a hand computation, a closed form, the
validity rule recomputed here with numpy, the paper's counts, or a property (a run bit-identical
to another). Training budgets are tiny (a few hundred steps of a 32-unit MLP on a few hundred
contexts), so the whole file runs in well under a minute on two CPU cores.
"""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import compose, required_overrides, tensors_equal
from hydra.utils import instantiate
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import settling.learning.checkpoints
import settling.models.critic
from settling.alignment import (
    alignment_report,
    cosine,
    fit_scale,
    local_lipschitz,
    relative_error,
)
from settling.errors import CheckpointError, ConfigError, TrainingError
from settling.experiments import train as train_experiment
from settling.experiments.evaluator import Experiment, evaluate, experiment_class, typed
from settling.learning.checkpoints import load_model, save_checkpoint
from settling.models.critic import MLPCritic, margin_loss, ranking_accuracy
from settling.models.proposal import MLPProposal
from settling.tasks.base import TRAIN_SPAWN_KEY, training_rng
from settling.tasks.geometric.core import (
    ConditionalMean,
    GeometricContext,
    is_valid,
    make_contexts,
)
from settling.tasks.geometric.data import DataConfig, load_or_build, training_contexts
from settling.tasks.geometric.task import GeometricConfig, GeometricTask

ROOT = Path(__file__).resolve().parents[1]
RADIUS, CLEARANCE = 0.25, 0.02        # the protocol: obstacle radius and the validity margin
SPLINE_DIM, WAYPOINTS_DIM = 7, 80     # the paper's 7 spline knots; 40 waypoints x 2
QUIET = ["trainer.tensorboard=false", "trainer.progress=false"]
SMALL_DATA = ["task.data.n_contexts=200", "task.data.heldout_contexts=50", "task.data.candidates_per_context=24"]
MODELS = {"proposal": "mlp_proposal", "critic": "mlp_critic"}
# A critic's hard negatives: Settling from the conditional mean on the critic being trained (named by its class).
MINING = ("mining.method={_target_:settling.methods.settling.Settling,proposal:mean,constraint:MLPCritic,"
          "operator:{tie_break:generator}}")


def _tiny(kind, cache, *extra):
    """The training config of ``python train/train.py task=geometric model=<kind's model>`` at a tiny size."""
    return compose("train", ["task=geometric", f"model={MODELS[kind]}", *QUIET, *SMALL_DATA,
                             f"task.data.cache_dir={cache}", "model.hidden=32", *extra])


def train(cfg, out_dir) -> dict:
    """What ``python train/train.py`` runs into its run directory: the typed config, then the one trainer."""
    return train_experiment.Train(typed(cfg), Path(out_dir)).run()


def _task(cfg) -> GeometricTask:
    spec = typed(cfg)
    return train_experiment.build_task(spec.task, dtype=spec.torch_dtype, device=spec.device)


def _untrained(cfg):
    """The model of a training config as training starts: built after torch.manual_seed(seed)."""
    task, spec = _task(cfg), typed(cfg)
    torch.manual_seed(spec.seed)
    return instantiate({**spec.model, **task.model_kwargs()}).eval()


def _space(state):
    return GeometricTask(GeometricConfig(state=state)).space


def _min_clearance(waypoints, centres):
    """Hand-rolled validity quantity: min over waypoints and obstacles of |w - c| - RADIUS. (B,)"""
    w = np.asarray(waypoints, dtype=float)                     # (B, N, 2)
    c = np.asarray(centres, dtype=float)                       # (B, K, 2)
    d = np.sqrt(((w[:, :, None, :] - c[:, None, :, :]) ** 2).sum(-1)) - RADIUS
    return d.reshape(len(w), -1).min(1)


pytestmark = pytest.mark.usefixtures("one_thread")



@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("data_cache")


@pytest.fixture(scope="module")
def trained(tmp_path_factory, cache):
    """A proposal and a critic trained briefly (200 steps each), shared by the tests below."""
    out = tmp_path_factory.mktemp("trained")
    p_cfg = _tiny("proposal", cache, "trainer.steps=200", "trainer.batch_size=64")
    c_cfg = _tiny("critic", cache, "trainer.steps=200", "trainer.batch_size=128")
    p_res = train(p_cfg, out / "proposal")
    c_res = train(c_cfg, out / "critic")
    return {"proposal_cfg": p_cfg, "critic_cfg": c_cfg, "proposal": p_res, "critic": c_res,
            "proposal_ckpt": out / "proposal" / "checkpoints" / "last.pt",
            "critic_ckpt": out / "critic" / "checkpoints" / "last.pt"}


# --- 1. margin loss --------------------------------------------------------------------------------
def test_margin_loss_on_hand_computed_pairs():
    e_pos = torch.tensor([0.0, 2.0, 1.0], requires_grad=True)
    e_neg = torch.tensor([3.0, 1.0, 1.0], requires_grad=True)
    loss = margin_loss(e_pos, e_neg, 1.0)
    # max(0, 0-3+1) = 0, max(0, 2-1+1) = 2, max(0, 1-1+1) = 1
    assert loss.tolist() == [0.0, 2.0, 1.0]
    loss.sum().backward()
    assert e_pos.grad.tolist() == [0.0, 1.0, 1.0]       # the hinge is active on pairs 2 and 3 only
    assert e_neg.grad.tolist() == [0.0, -1.0, -1.0]
    # Exactly at the margin (E- - E+ = m) the pair costs nothing; just inside it costs the shortfall.
    assert margin_loss(torch.tensor([0.0, 0.0]), torch.tensor([0.5, 0.25]), 0.5).tolist() == [0.0, 0.25]


# --- 2. critic labels follow the validity rule -----------------------------------------------------
@pytest.mark.parametrize("state", ["spline", "waypoints"])
@pytest.mark.parametrize("positive_margin", [0.0, 0.03])
def test_critic_labels_agree_with_validity_rule(tmp_path, state, positive_margin):
    cfg = DataConfig(n_contexts=40, heldout_contexts=10, candidates_per_context=24,
                     positive_margin=positive_margin, cache_dir=str(tmp_path))
    space = _space(state)
    data = load_or_build(cfg, space, "critic")
    for split in ("train", "heldout"):
        d = data[split]
        C, P, D = d["positives"].shape
        Q = d["negatives"].shape[1]
        assert C > 0 and P == cfg.positives_per_context and Q == cfg.negatives_per_context and D == space.dim
        centres = d["centres"].double()
        rep_p = GeometricContext(centres.repeat_interleave(P, 0), torch.zeros(C * P, dtype=torch.int64))
        rep_q = GeometricContext(centres.repeat_interleave(Q, 0), torch.zeros(C * Q, dtype=torch.int64))
        wp_pos = space.decode(d["positives"].double().reshape(C * P, D))
        wp_neg = space.decode(d["negatives"].double().reshape(C * Q, D))
        # Positives: min clearance >= 0.02 + margin, recomputed by hand; hence also valid by the rule.
        assert (_min_clearance(wp_pos, rep_p.centres) >= CLEARANCE + positive_margin - 1e-12).all()
        assert bool(is_valid(wp_pos, rep_p).all())
        # Negatives: every one fails the rule, and by hand its clearance is below 0.02.
        assert not bool(is_valid(wp_neg, rep_q).any())
        assert (_min_clearance(wp_neg, rep_q.centres) < CLEARANCE).all()
        # The features a critic reads are the obstacles' vertical offsets of the same contexts.
        assert torch.equal(d["features"].double(), centres[..., 1])


# --- 3. training contexts never coincide with evaluation contexts ----------------------------------
def test_training_contexts_are_disjoint_from_evaluation(tmp_path):
    cfg = DataConfig(n_contexts=300, heldout_contexts=50, candidates_per_context=24, cache_dir=str(tmp_path))
    seq = training_rng(cfg.seed).bit_generator.seed_seq
    assert seq.spawn_key == (TRAIN_SPAWN_KEY,) and seq.entropy == cfg.seed
    assert np.random.default_rng(0).bit_generator.seed_seq.spawn_key == ()   # evaluation streams carry none

    train = training_contexts(cfg, cfg.n_contexts)
    held = training_contexts(cfg, cfg.heldout_contexts, offset=cfg.n_contexts)
    critic_data = load_or_build(cfg, _space("spline"), "critic")
    layouts = torch.cat((train.centres, held.centres, critic_data["train"]["centres"].double(),
                         critic_data["heldout"]["centres"].double())).flatten(1)          # (M, 4)
    for jitter in (0.08, cfg.jitter):
        ev = make_contexts(range(1000), jitter).centres.flatten(1)                        # (1000, 4)
        gap = torch.cdist(layouts, ev, p=float("inf"))                                      # (M, 1000)
        assert bool((gap > 0).all()), f"a training layout equals an evaluation layout at jitter {jitter}"
    # Ids are negative (never an evaluation seed), and train / held-out ids do not overlap.
    ids = torch.cat((train.seeds, held.seeds))
    assert bool((ids < 0).all()) and len(set(ids.tolist())) == len(ids)
    # The held-out split really is different layouts, not a copy of the first training ones.
    assert bool((torch.cdist(held.centres.flatten(1), train.centres.flatten(1), p=float("inf")) > 0).all())


# --- 4. a briefly trained proposal heads for the conditional mean, and is invalid there ------------
def test_trained_proposal_moves_toward_conditional_mean_and_fails_alone(trained):
    cfg = trained["proposal_cfg"]
    task = _task(cfg)
    data = load_or_build(task.cfg.data, task.space, "proposal")
    untrained = _untrained(cfg)
    model, _ = load_model(trained["proposal_ckpt"], MLPProposal, space=task.space.spec())
    feats = data["heldout"]["features"].float()
    target_mean = data["train"]["targets"].float().mean(0)
    with torch.no_grad():
        d_untrained = float((untrained(feats) - target_mean).norm(dim=1).mean())
        d_trained = float((model(feats) - target_mean).norm(dim=1).mean())
    # (the mean training demonstration: on this task, where both modes are the same in every context, the
    # conditional mean)
    assert trained["proposal"]["heldout"]["dist_to_mean_demonstration"] < 0.5 * d_untrained
    assert d_trained < 0.5 * d_untrained

    # Against the analytic conditional mean (all spline heights 0), on the paper's contexts.
    paper = make_contexts(range(100), 0.08)
    mean = ConditionalMean(model.space)(paper)
    assert torch.allclose(mean, torch.zeros_like(mean), atol=1e-12)      # the mean path is y = 0
    with torch.no_grad():
        s_trained = model(paper).double()
        s_untrained = untrained(paper).double()
    # (Looser than above: the empirical target mean sits a little off the analytic one after 200 steps.)
    assert (s_trained - mean).norm(dim=1).mean() < 0.75 * (s_untrained - mean).norm(dim=1).mean()
    # Learned Theorem 1: the squared-loss proposal alone collides on every paper context.
    assert not bool(is_valid(model.space.decode(s_trained), paper).any())


# --- 5. a briefly trained critic ranks held-out pairs --------------------------------------------
def _pairwise_accuracy(model, split):
    """Brute force: for each context, each (positive, negative) pair, is E(s+) < E(s-)?"""
    wins = total = 0
    with torch.no_grad():
        for c in range(len(split["features"])):
            f = split["features"][c].float()
            ep = [float(model(s[None].float(), f[None])) for s in split["positives"][c]]
            en = [float(model(s[None].float(), f[None])) for s in split["negatives"][c]]
            wins += sum(a < b for a in ep for b in en)
            total += len(ep) * len(en)
    return wins / total


def test_trained_critic_ranks_heldout_pairs_above_chance(trained):
    cfg = trained["critic_cfg"]
    task = _task(cfg)
    held = load_or_build(task.cfg.data, task.space, "critic")["heldout"]
    model, _ = load_model(trained["critic_ckpt"], MLPCritic, space=task.space.spec())
    untrained = _untrained(cfg)
    acc = _pairwise_accuracy(model, held)
    acc0 = _pairwise_accuracy(untrained, held)
    assert acc > 0.75
    assert acc0 < acc and abs(acc0 - 0.5) < 0.2
    _, held_pairs = task.training_data("critic_pairs")          # the held-out pairs the trainer scores on
    assert ranking_accuracy(model, held_pairs) == pytest.approx(acc, abs=1e-12)
    assert trained["critic"]["heldout"]["ranking_accuracy"] == pytest.approx(acc, abs=1e-12)


# --- 6. gradient alignment on constructed cases ----------------------------------------------------
def _orthogonal_unit(g, gen):
    """A unit vector per row orthogonal to that row of g (Gram-Schmidt on a random draw)."""
    r = torch.randn(g.shape, generator=gen, dtype=g.dtype)
    r = r - (r * g).sum(1, keepdim=True) / (g * g).sum(1, keepdim=True) * g
    return r / r.norm(dim=1, keepdim=True)


def test_delta_scale_and_cosine_on_constructed_gradients():
    gen = torch.Generator().manual_seed(0)
    g = torch.randn(50, 7, generator=gen, dtype=torch.float64)
    e = 0.3 * g.norm(dim=1, keepdim=True) * _orthogonal_unit(g, gen)          # |e| = 0.3 |g|, e _|_ g
    gt = g + e
    assert torch.allclose(relative_error(gt, g), torch.full((50,), 0.3, dtype=torch.float64), atol=1e-12)
    # Closed forms for an orthogonal error of relative size t = 0.3: cos = 1/sqrt(1+t^2),
    # alpha = 1/(1+t^2), calibrated error = t/sqrt(1+t^2) (the sine of the angle).
    t2 = 0.09
    assert torch.allclose(cosine(gt, g), torch.full((50,), 1 / math.sqrt(1 + t2), dtype=torch.float64), atol=1e-12)
    assert fit_scale(gt, g) == pytest.approx(1 / (1 + t2), abs=1e-12)
    assert torch.allclose(relative_error(gt, g, 1 / (1 + t2)),
                          torch.full((50,), 0.3 / math.sqrt(1 + t2), dtype=torch.float64), atol=1e-12)
    # A pure rescale g~ = c g: alpha = 1/c, calibrated delta 0, cosine 1, raw delta |c - 1|.
    for c in (0.25, 3.0):
        assert fit_scale(c * g, g) == pytest.approx(1 / c, rel=1e-12)
        assert relative_error(c * g, g, 1 / c).abs().max() < 1e-12
        assert torch.allclose(cosine(c * g, g), torch.ones(50, dtype=torch.float64), atol=1e-12)
        assert torch.allclose(relative_error(c * g, g), torch.full((50,), abs(c - 1), dtype=torch.float64))


def test_alignment_report_on_hand_built_record():
    K, B, D, c, lr = 2, 4, 3, 2.0, 0.1
    gen = torch.Generator().manual_seed(1)
    g = torch.randn(K, B, D, generator=gen, dtype=torch.float64)
    g[1, 3] = 0.0                                                # |g| = 0: excluded from delta statistics
    applied = torch.tensor([[1.0, 1.0, 20.0, 20.0], [1.0, 1.0, 20.0, 1.0]], dtype=torch.float64)
    e_an = torch.full((K, B), 5.0, dtype=torch.float64)
    # The analytic energy went down exactly on the unclipped steps (applied scale 1).
    e_next = torch.where(applied == 1.0, 4.0, 6.0).double()
    e_con = torch.tensor([[1.0, 0.0, 1.0, 0.0], [1.0, 1.0, 0.0, 0.0]], dtype=torch.float64)   # active where > 0
    rec = {"g_learned": c * g, "g": g, "applied_scale": applied, "E_analytic": e_an, "E_analytic_next": e_next,
           "E_constraint": e_con, "L": torch.ones(K, B, dtype=torch.float64), "lr": lr}
    rep = alignment_report(rec)
    assert rep["alpha"] == pytest.approx(1 / c, rel=1e-12)
    assert rep["lr"] == lr
    a = rep["all_steps"]
    assert a["n_states"] == 8 and a["excluded_fraction"] == pytest.approx(1 / 8)
    assert a["delta_raw"]["median"] == pytest.approx(abs(c - 1), abs=1e-12)
    assert a["delta_cal"]["median"] == pytest.approx(0.0, abs=1e-12) and a["delta_cal"]["n"] == 7
    assert a["cosine"]["median"] == pytest.approx(1.0, abs=1e-12)
    assert a["frac_delta_cal_lt_1"] == 1.0
    # Lemma 2 with delta = 0 and L = 1: the step bound is 2. The applied eta is lr * scale / alpha:
    # 0.1 * 1 * 2 = 0.2 (held) or 0.1 * 20 * 2 = 4 (failed). Held: (0,0), (0,1), (1,0), (1,1).
    assert a["lemma_step_bound"]["median"] == pytest.approx(2.0)
    assert a["lemma"]["conditions_held"] == 4 and a["lemma"]["descent_when_held"] == 1.0
    assert a["lemma"]["conditions_failed"] == 3 and a["lemma"]["descent_when_failed"] == 0.0
    act = rep["constraint_active"]
    assert act["n_states"] == 4                                  # (0,0), (0,2), (1,0), (1,1)
    assert act["lemma"]["conditions_held"] == 3 and act["lemma"]["conditions_failed"] == 1
    assert rep["constraint_inactive"]["n_states"] == 4
    assert rep["constraint_inactive"]["excluded_fraction"] == pytest.approx(1 / 4)


@pytest.mark.parametrize("free", [None, [True, False, True, True, True, False]])
@pytest.mark.parametrize("eigs", [[6.0, 2.5, 1.0, 0.5, 0.2, 0.1], [-7.0, 3.0, 2.0, 1.0, -0.5, 0.0]])
def test_local_lipschitz_of_a_quadratic_is_its_top_eigenvalue(free, eigs):
    gen = torch.Generator().manual_seed(2)
    B, D = 3, len(eigs)
    q, _ = torch.linalg.qr(torch.randn(B, D, D, generator=gen, dtype=torch.float64))
    A = q @ torch.diag(torch.tensor(eigs, dtype=torch.float64)) @ q.transpose(1, 2)         # (B, D, D)

    def quadratic(s, ctx):                                       # 0.5 s^T A s, per row; ctx is A
        return 0.5 * torch.einsum("bi,bij,bj->b", s, ctx, s)

    s = torch.randn(B, D, generator=gen, dtype=torch.float64)
    mask = None if free is None else torch.tensor(free, dtype=torch.float64)
    lam = local_lipschitz(quadratic, s, A, iters=300, free=mask)
    keep = np.ones(D, bool) if free is None else np.array(free)
    ref = [np.abs(np.linalg.eigvalsh(A[b].numpy()[np.ix_(keep, keep)])).max() for b in range(B)]
    np.testing.assert_allclose(lam.numpy(), ref, rtol=1e-6)


# --- 7. every config composes and instantiates -----------------------------------------------------
@pytest.mark.parametrize("experiment", sorted(p.stem for p in (ROOT / "configs" / "experiment").glob("*.yaml")))
def test_eval_config_composes_with_each_experiment(compose_cfg, experiment, tmp_path):
    cfg = compose_cfg("eval", [f"experiment={experiment}", *required_overrides(experiment, tmp_path)])
    cls = experiment_class(cfg)
    assert issubclass(cls, Experiment)
    schema = {"slalom_full": "slalom", "panda_full": "panda"}.get(experiment, experiment)   # variants of the two
    assert cls.name == schema
    spec = typed(cfg)                                                    # the whole typed config builds
    assert isinstance(spec, cls.Config)
    assert cfg.name == experiment == spec.name


@pytest.mark.parametrize("name, cls", [("mlp_proposal", MLPProposal), ("mlp_critic", MLPCritic)])
@pytest.mark.parametrize("state, dim", [("spline", SPLINE_DIM), ("waypoints", WAYPOINTS_DIM)])
def test_train_configs_compose_and_build_the_model(compose_cfg, name, cls, state, dim):
    cfg = compose_cfg("train", ["task=geometric", f"model={name}", f"task.state={state}"])
    task = _task(cfg)
    model = instantiate({**cfg.model, **task.model_kwargs()})
    assert type(model) is cls and model.state_dim == dim
    feats = torch.tensor([[0.05, -0.03], [0.0, 0.0]])
    if cls is MLPProposal:
        out = model(feats)
        assert out.shape == (2, dim)
        # The path is pinned to start (-1, 0) and goal (1, 0) whatever the weights.
        wp = model.space.decode(out.double())
        assert torch.allclose(wp[:, 0], torch.tensor([-1.0, 0.0], dtype=torch.float64), atol=1e-6)
        assert torch.allclose(wp[:, -1], torch.tensor([1.0, 0.0], dtype=torch.float64), atol=1e-6)
    else:
        assert model(torch.zeros(2, dim), feats).shape == (2,)


# --- 8. checkpoint validation and atomic writes ----------------------------------------------------
def test_checkpoint_errors_name_the_problem(tmp_path, trained, cache):
    good = trained["proposal_ckpt"]
    spline = _space("spline").spec()
    model, payload = load_model(good, MLPProposal, space=spline)          # the positive control
    assert payload["meta"]["step"] == 200 and payload["meta"]["final"] is True

    for cls in (MLPProposal, MLPCritic):
        with pytest.raises(CheckpointError, match="python train/train.py"):
            load_model(tmp_path / "missing.pt", cls)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(np.random.default_rng(0).bytes(512))
    with pytest.raises(CheckpointError):
        load_model(junk, MLPProposal)
    plain = tmp_path / "plain.pt"
    torch.save({"weights": torch.zeros(3)}, plain)
    with pytest.raises(CheckpointError, match="not a settling checkpoint"):
        load_model(plain, MLPProposal)
    with pytest.raises(CheckpointError, match="holds a MLPProposal, but a MLPCritic was expected"):
        load_model(good, MLPCritic)

    wp_dir = tmp_path / "wp"
    train(_tiny("proposal", cache, "task.state=waypoints", "trainer.steps=2", "trainer.batch_size=8"), wp_dir)
    wp_ckpt = wp_dir / "checkpoints" / "last.pt"
    assert load_model(wp_ckpt, MLPProposal, space=_space("waypoints").spec())[0].state_dim == WAYPOINTS_DIM
    with pytest.raises(CheckpointError, match="waypoints"):
        load_model(wp_ckpt, MLPProposal, space=spline)

    tampered = torch.load(good, weights_only=True)
    key = next(k for k, v in tampered["state_dict"].items() if v.ndim == 2)
    tampered["state_dict"][key] = torch.zeros(tampered["state_dict"][key].shape[0] + 1, 3)
    bad = tmp_path / "tampered.pt"
    torch.save(tampered, bad)
    with pytest.raises(CheckpointError, match="state_dict") as err:
        load_model(bad, MLPProposal)
    assert key in str(err.value)                                 # the message names the offending tensor


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "checkpoints" / "last.pt"
    model_cfg = {"_target_": "settling.models.proposal.MLPProposal", **GeometricTask().model_kwargs(), "hidden": 8}
    model = instantiate(model_cfg)
    save_checkpoint(path, model, model_cfg, {"seed": 0}, {"step": 1})
    assert sorted(p.name for p in path.parent.iterdir()) == ["last.pt"]     # no temp file left behind
    before = path.read_bytes()

    def partial_save(obj, f, *args, **kwargs):
        with open(f, "wb") as fh:
            fh.write(before[: len(before) // 3])
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(settling.learning.checkpoints.torch, "save", partial_save)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(1.0)
    with pytest.raises(OSError, match="simulated"):
        save_checkpoint(path, model, model_cfg, {"seed": 0}, {"step": 2})
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert load_model(path, MLPProposal)[1]["meta"]["step"] == 1


# --- 9. a non-finite loss stops training and keeps the last good checkpoint ------------------------
def test_nan_loss_stops_training_and_keeps_last_good_checkpoint(tmp_path, cache, monkeypatch):
    real, calls = settling.models.critic.margin_loss, {"n": 0}

    def nan_after_25(e_pos, e_neg, margin):
        calls["n"] += 1
        out = real(e_pos, e_neg, margin)
        return out * float("nan") if calls["n"] > 25 else out    # batch 26 (after 25 steps) goes NaN

    monkeypatch.setattr(settling.models.critic, "margin_loss", nan_after_25)
    cfg = _tiny("critic", cache, "trainer.steps=40", "trainer.ckpt_every=10", "trainer.batch_size=32")
    with pytest.raises(TrainingError) as err:
        train(cfg, tmp_path)
    msg = str(err.value)
    assert "nan" in msg.lower() and "step 25" in msg and "step 20" in msg and "last.pt" in msg
    ckpt = tmp_path / "checkpoints" / "last.pt"
    model, payload = load_model(ckpt, MLPCritic, space=_space("spline").spec())
    assert payload["meta"]["step"] == 20 and payload["meta"]["final"] is False
    assert all(torch.isfinite(p).all() for p in model.parameters())
    assert not (tmp_path / "train_metrics.json").exists()


# --- 10. resuming reproduces the uninterrupted run bit for bit -------------------------------------
class _Crash(Exception):
    pass


@pytest.mark.parametrize("interruption", ["stopped", "crashed"])
@pytest.mark.parametrize("hard_negatives", [False, True])
def test_critic_resume_is_bit_identical(tmp_path, cache, monkeypatch, interruption, hard_negatives):
    N = 24
    extra = ["trainer.batch_size=32", "trainer.eval_every=5", "trainer.ckpt_every=6"]
    if hard_negatives:   # mining settles the critic; the mined pool is part of the state to restore
        extra += [MINING, "mining.every=5", "mining.contexts=16", "operator.steps=8"]
    train(_tiny("critic", cache, f"trainer.steps={N}", *extra), tmp_path / "full")

    run = tmp_path / "interrupted"
    if interruption == "stopped":
        train(_tiny("critic", cache, f"trainer.steps={N // 2}", *extra), run)
    else:   # killed mid-run: checkpoint at step 12, then three more steps lost
        real, calls = settling.models.critic.margin_loss, {"n": 0}

        def crash_at_16(*args):
            calls["n"] += 1
            if calls["n"] == N // 2 + 4:
                raise _Crash
            return real(*args)

        monkeypatch.setattr(settling.models.critic, "margin_loss", crash_at_16)
        with pytest.raises(_Crash):
            train(_tiny("critic", cache, f"trainer.steps={N}", *extra), run)
        monkeypatch.undo()
    assert torch.load(run / "checkpoints" / "last.pt", weights_only=True)["meta"]["step"] == N // 2
    res = train(_tiny("critic", cache, f"trainer.steps={N}", "trainer.resume=true", *extra), run)
    assert res["steps"] == N

    a = torch.load(tmp_path / "full" / "checkpoints" / "last.pt", weights_only=True)
    b = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    assert a["state_dict"].keys() == b["state_dict"].keys()
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k
    assert tensors_equal(a["trainer"], b["trainer"])           # optimiser moments, samplers, mined pool
    if hard_negatives:
        assert a["trainer"]["extra"]["states"] is not None      # the pool was mined (and restored)
    # The runs did train: the final weights differ from a fresh model's with the same seed.
    fresh = _untrained(_tiny("critic", cache)).state_dict()
    assert not all(torch.equal(fresh[k], a["state_dict"][k]) for k in fresh)


# --- 11. end to end: train both, evaluate experiment=learned ---------------------------------------
ROW_FIELDS = {"valid", "n", "success", "collision_rate", "smoothness", "clearance", "failed_seeds"}


def _learned(trained, *extra):
    """experiment=learned on the two trained checkpoints, without the samplers (they need models of their own)."""
    return ["experiment=learned", f"models.mse.checkpoint={trained['proposal_ckpt']}",
            f"models.critic.checkpoint={trained['critic_ckpt']}", "samplers=[]", "figures.enabled=false", *extra]


def test_learned_experiment_end_to_end(trained, compose_cfg, tmp_path):
    cfg = compose_cfg("eval", _learned(trained, "tensorboard=false", "contexts.n=10", "heldout.n=10",
                                       "lipschitz_iters=3", "sweep.jitters=[0.08]", "sweep.sigmas=[0.3]"))
    evaluate(cfg, tmp_path)
    m = json.loads((tmp_path / "metrics.json").read_text())
    for p in ("mean", "mlp"):
        for e in ("none", "analytic", "critic"):
            row = m["grid"][p][e]
            assert ROW_FIELDS <= set(row), (p, e)
            assert row["n"] == 10 and row["success"] == pytest.approx(row["valid"] / 10)
            assert row["collision_rate"] == pytest.approx(1 - row["valid"] / 10)
            assert len(row["failed_seeds"]) == 10 - row["valid"] and set(row["failed_seeds"]) <= set(range(10))
    assert m["grid"]["mean"]["none"]["valid"] == 0           # the conditional mean collides everywhere
    assert m["grid"]["mlp"]["none"]["valid"] == 0            # so does the squared-loss proposal
    # The analytic row is the paper's settling on seeds 0-9, all of which it solves (its one failure is seed 25).
    assert m["grid"]["mean"]["analytic"]["valid"] == 10
    assert [(r["sweep"], r["n"]) for r in m["sweep_learned"]] == [("jitter", 10), ("sigma", 10)]
    for block in ("all_steps", "constraint_active"):
        assert {"n_states", "delta_raw", "delta_cal", "cosine", "lemma"} <= set(m["alignment"][block])
    assert m["alignment"]["all_steps"]["n_states"] == 10 * cfg.operator.steps
    assert {"mean.analytic", "mlp.critic", "mlp.none"} <= set(m["heldout"])
    # The checkpoints were loaded, not trained.
    assert {n: m["training"][n]["loaded"] for n in ("mse", "critic")} == {"mse": True, "critic": True}


def test_learned_experiment_with_a_missing_checkpoint_says_how_to_train(compose_cfg, tmp_path):
    missing = tmp_path / "nowhere" / "last.pt"
    with pytest.raises(CheckpointError, match="checkpoint not found") as err:
        evaluate(compose_cfg("eval", ["experiment=learned", "figures.enabled=false", "samplers=[]",
                                      f"models.mse.checkpoint={missing}"]), tmp_path / "api")
    assert str(missing) in str(err.value) and "python train/train.py" in str(err.value)
    r = subprocess.run([sys.executable, str(ROOT / "eval" / "evaluate.py"), "experiment=learned", "samplers=[]",
                        f"models.mse.checkpoint={missing}", f"hydra.run.dir={tmp_path / 'cli'}"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error:") and str(missing) in lines[0] and "python train/train.py" in lines[0]


# --- 12. a Hydra multirun of the critic trainer ----------------------------------------------------
def test_critic_multirun_sweep(tmp_path):
    sweep = tmp_path / "sweep"
    r = subprocess.run([sys.executable, str(ROOT / "train" / "train.py"), "-m", "task=geometric", "model=mlp_critic",
                        "model.margin=0.5,1", "seed=0", "trainer.steps=5", "task.data.n_contexts=20",
                        "task.data.heldout_contexts=5", "trainer.tensorboard=false", "trainer.progress=false",
                        "trainer.threads=1", f"task.data.cache_dir={tmp_path / 'cache'}", f"hydra.sweep.dir={sweep}"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300,
                       env={**os.environ, "HYDRA_FULL_ERROR": "1"})
    assert r.returncode == 0, r.stderr[-2000:]
    runs = sorted(p for p in sweep.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert len(runs) == 2 and all(p.name.startswith("model.margin=") for p in runs)   # named after the overrides
    margins = set()
    for run in runs:
        _, payload = load_model(run / "checkpoints" / "last.pt", MLPCritic)
        assert payload["meta"]["step"] == 5
        margins.add(payload["config"]["model"]["margin"])
    assert margins == {0.5, 1.0}


def test_resume_refuses_a_changed_config_and_a_checkpoint_of_the_other_kind(tmp_path, cache):
    run = tmp_path / "run"
    train(_tiny("critic", cache, "trainer.steps=4"), run)
    with pytest.raises(ConfigError, match=r"model\.margin"):
        train(_tiny("critic", cache, "trainer.steps=8", "trainer.resume=true", "model.margin=2.0"), run)
    # A proposal resumed from the critic's checkpoint: refused, naming the model's class as what differs.
    with pytest.raises(ConfigError, match=r"model\._target_"):
        train(_tiny("proposal", cache, "trainer.steps=8", "trainer.resume=true"), run)
    # Only the budget changed: resume is allowed.
    assert train(_tiny("critic", cache, "trainer.steps=8", "trainer.resume=true"), run)["steps"] == 8


def _event_tags(tb_dir):
    acc = EventAccumulator(str(tb_dir), size_guidance={"histograms": 0, "images": 0, "scalars": 0})
    acc.Reload()
    return acc.Tags()


def test_tensorboard_holds_the_data_of_training_and_evaluation(trained, cache, compose_cfg, tmp_path):
    """The event files hold the numbers, not only pictures: read them back."""
    run = tmp_path / "critic"
    train(_tiny("critic", cache, "trainer.steps=6", "trainer.log_every=3", "trainer.figure_every=6",
                "trainer.batch_size=32", "trainer.tensorboard=true"), run)
    tags = _event_tags(run / "tb")
    assert {"train/loss", "train/margin_violation_rate", "heldout/ranking_accuracy"} <= set(tags["scalars"])
    assert {"train/energies/positives", "train/energies/negatives"} <= set(tags["histograms"])
    assert any(t.startswith("figures/") for t in tags["images"])

    cfg = compose_cfg("eval", _learned(trained, "tensorboard=true", "contexts.n=5", "heldout.n=5",
                                       "sweep.jitters=[0.08]", "sweep.sigmas=[0.3]"))
    m = evaluate(cfg, tmp_path / "eval")
    # Lemma 2 on the descended energy (every step of 5 paths) and the alignment by region, kept apart
    d = m["descended"]
    assert d["lemma"]["steps"] == d["paths"] * d["steps"] == 5 * cfg.operator.steps
    assert set(d["by_term"]["constraint_vs_barrier"]) == {"colliding", "margin", "free", "active"}
    tags = _event_tags(tmp_path / "eval" / "tb")
    scalars, hists = set(tags["scalars"]), set(tags["histograms"])
    # Sweeps are curves over the swept value; single-point results live in the tables, not as scalars.
    assert scalars == {"sweep/learned Settling (MSE + critic)/success_vs_jitter_x100",
                       "sweep/learned Settling (MSE + critic)/success_vs_sigma_x100"}
    acc = EventAccumulator(str(tmp_path / "eval" / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    assert [e.step for e in acc.Scalars("sweep/learned Settling (MSE + critic)/success_vs_jitter_x100")] == [8]
    for region in ("all_steps", "constraint_active", "constraint_inactive"):
        assert {f"alignment/{region}/{k}" for k in ("delta_raw", "delta_cal", "cosine")} <= hists


def test_training_workers_take_the_longest_model_first(tmp_path, monkeypatch):
    """Models with no dependency go to the workers longest first (training steps as the cost), whatever order
    the config lists them in, so the longest never starts last."""
    import settling.components
    from settling.learning.loop import TrainerConfig
    from settling.learning.train import ModelSpec

    class Handed(Exception):
        pass

    def hand(_components, names, _workers):          # the pool, handed the models in the order it would start them
        raise Handed(names)

    class NoFixedParts:
        def fixed_components(self):
            return {}

    monkeypatch.setattr(settling.components, "TrainingPool", hand)
    specs = {n: ModelSpec(model={"_target_": "unused"}, trainer=TrainerConfig(steps=s))
             for n, s in (("short", 10), ("long", 1000), ("middle", 100), ("also_short", 10))}
    comps = settling.components.Components(NoFixedParts(), None, specs, {}, models_dir=tmp_path, seed=0)
    with pytest.raises(Handed) as handed:
        comps.train([], models=list(specs), workers=2)
    assert handed.value.args[0] == ["long", "middle", "short", "also_short"]


def test_a_critic_trains_beside_the_workers_once_the_models_it_mines_with_are_done(tmp_path, monkeypatch):
    """With workers, a model whose mining uses another trains in the main process as soon as that one is
    done, not after every worker model: here the critic mines with 'short', and 'long' is still training."""
    import torch.nn as nn

    import settling.components
    from settling.learning.loop import TrainerConfig
    from settling.learning.train import ModelSpec
    from settling.tasks.base import MiningConfig

    events = []

    class Pool:                                   # records when the main process waits for a worker's model
        def __init__(self, _components, names, _workers):
            self.names = names

        def __enter__(self):
            return self

        def __exit__(self, *_):
            return False

        def __contains__(self, name):
            return name in self.names

        def result(self, name):
            events.append(("wait", name))
            return {"steps": 1}

    def load_or_train(name, *_args, **_kwargs):
        events.append(("load" if name != "critic" else "train", name))
        return nn.Linear(1, 1), {"steps": 1}

    class NoFixedParts:
        def fixed_components(self):
            return {}

        def model_kwargs(self):
            return {}

    monkeypatch.setattr(settling.components, "TrainingPool", Pool)
    monkeypatch.setattr(settling.components, "load_or_train", load_or_train)
    monkeypatch.setattr(settling.components, "reuse_record", lambda *a, **k: {})
    mine = {"_target_": "settling.methods.settling.Settling", "proposal": "short", "constraint": "critic"}
    specs = {"long": ModelSpec(model={"_target_": "unused"}, trainer=TrainerConfig(steps=1000)),
             "short": ModelSpec(model={"_target_": "unused"}, trainer=TrainerConfig(steps=10)),
             "critic": ModelSpec(model={"_target_": "unused"}, trainer=TrainerConfig(steps=10),
                                 mining=MiningConfig(method=mine))}
    from settling.operator import OperatorConfig
    comps = settling.components.Components(NoFixedParts(), OperatorConfig(), specs, {}, models_dir=tmp_path, seed=0)
    trained = comps.train([], models=["long", "critic"], workers=2)
    assert events == [("wait", "short"), ("load", "short"), ("train", "critic"), ("wait", "long"), ("load", "long")]
    assert set(trained) == {"long", "short", "critic"} and list(comps.training) == comps.needed([], ["long", "critic"])
    events.clear()
    settling.components.Components(NoFixedParts(), OperatorConfig(), specs, {}, models_dir=tmp_path, seed=0).train(
        [], models=["long", "critic"], workers=1)          # one process: the models in their order, no pool
    assert [e for e in events if e[0] != "wait"] == [("load", "long"), ("load", "short"), ("train", "critic")]
