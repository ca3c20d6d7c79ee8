"""Training every learned slalom method with the one loop (``settling.learning.loop.fit``).

Each ``train_<method>(s, data, out_dir)`` takes the experiment's ``slalom`` config, the training
set of ``settling.slalom.data.training_set`` and a run directory; it returns (model, train metrics)
and leaves ``checkpoints/last.pt`` and TensorBoard events there. ``load_or_train`` reuses a
checkpoint whose recorded config equals the current one and refuses (names the keys) otherwise.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from settling.checkpoints import CheckpointError, load_model, read_checkpoint
from settling.errors import ConfigError
from settling.learning.critic import margin_critic_objective
from settling.learning.loop import _config_changes, fit
from settling.learning.losses import ranking_accuracy
from settling.learning.models import (
    DDPM,
    CompositionalCritic,
    IBCEnergy,
    MDNProposal,
    MLPCritic,
    MLPProposal,
)
from settling.learning.trainers import build_model, train_on_demonstrations
from settling.slalom.data import context_from
from settling.tasks.base import Demonstrations
from settling.tasks.slalom import (
    class_init_paths,
    clearances,
    is_valid,
    n_knots,
    path_length,
    task_space,
)

# A slalom model config's ``type`` -> its class (what a checkpoint is rebuilt as).
MODEL_CLASSES = {"mse": MLPProposal, "critic": MLPCritic, "comp_critic": CompositionalCritic, "mdn": MDNProposal,
                 "ddpm": DDPM, "ibc": IBCEnergy}
CRITIC_TYPES = ("critic", "comp_critic")


def _space_kwargs(s) -> dict:
    t = s.task
    return {"state": t.state, "n_features": 4 * max(s.train_ks), "n_waypoints": t.n_waypoints,
            "n_knots": n_knots(t) if t.state == "spline" else None}


class Split:
    """Demonstrations of a set of contexts: features per context, demos with their context index."""

    def __init__(self, data: dict, which: str):
        n_train = data["n_train"]
        ctx_all = context_from(data["contexts"])
        d = data["demos"]
        lo, hi = (0, n_train) if which == "train" else (n_train, len(ctx_all))
        keep = (d["context"] >= lo) & (d["context"] < hi)
        self.ctx = ctx_all[torch.arange(lo, hi)]
        self.feats = self.ctx.features().float()
        self.states = d["states"][keep]
        self.ci = d["context"][keep] - lo
        self.code = d["code"][keep]
        self.length = d["length"][keep]
        self.shortest = d["shortest"][lo:hi]

    def __len__(self):
        return len(self.states)

    def demonstrations(self) -> Demonstrations:
        return Demonstrations(self.ctx, self.states, self.ci, length=self.length, code=self.code)


def _cfg(s, method: str, model_kw: dict, mining: dict | None = None):
    """The config a model's checkpoint records (and is reused under): its own block, the task, the
    planner, the training data, and for a critic with hard negatives the mining method and operator."""
    m = s.models[method]
    trainer = {"steps": m.steps, "batch_size": m.batch_size, "lr": m.lr, "progress": s.progress,
               "log_every": 50, "eval_every": max(1, m.steps // 4), "figure_every": 10 ** 9,
               "ckpt_every": max(1, m.steps // 4), "threads": 1, "weight_decay": 0.0, "resume": False}
    return OmegaConf.create({"name": f"slalom_{method}", "seed": s.train_seed, "tensorboard": s.train_tensorboard,
                             "model": model_kw, "trainer": trainer, "method": m, "task": s.task, "planner": s.planner,
                             "data": {"train_contexts": s.train_contexts, "heldout_contexts": s.heldout_contexts,
                                      "ks": list(s.train_ks), "train_seed": s.train_seed},
                             **({"mining": mining} if mining else {})})


def _fit(model, method, s, loss, evaluate, out_dir, extra_state=None, mining=None):
    cfg = _cfg(s, method, dict(model.hparams), mining)
    torch.manual_seed(s.train_seed)
    result = fit(model, loss, cfg, Path(out_dir), evaluate=evaluate, figures=lambda: {}, extra_state=extra_state,
                 meta={"kind": model.kind, "method": method, "state_dim": model.state_dim})
    model.eval()
    return model, result


# --- the demonstration-fitted models: the one trainer of settling.learning -------------------------------
def train_demonstration_model(name: str, s, data, out_dir):
    """The model ``slalom.models.<name>`` (an MSE proposal, an MDN, a DDPM or IBC), fitted to the slalom
    demonstrations."""
    tr, ho = Split(data, "train").demonstrations(), Split(data, "heldout").demonstrations()
    m = s.models[name]
    return train_on_demonstrations(lambda: build_model(m.type, m, _space_kwargs(s)), tr, ho, m, s.train_seed,
                                   lambda model: _cfg(s, name, dict(model.hparams)), out_dir, {"method": name})


# --- margin critic ------------------------------------------------------------------------------------
def critic_pairs(split: Split, s, rng: np.random.Generator, c) -> dict:
    """Positive and negative states per context, from the demonstrations, labelled by rule:

    - positive: a demonstration (+ noise of std ``pos_noise``) that clears every obstacle by
      clearance + ``positive_margin``, and whose class is no longer than ``positive_length_ratio``
      times the context's shortest demonstration;
    - negative: anything that fails the validity rule, any longer-class demonstration (when the
      ratio is finite), and any 'inflated' demonstration (pushed away from the line y = 0 by a
      factor in ``inflate``) whose path is ``quality_gap`` longer than the one it came from.
    Candidates: demonstrations + noise at several scales, mixtures of two demonstrations of the same
    context (mean-collapse states), class initialisations of random (also infeasible) classes, and
    inflated demonstrations.

    ``negatives='invalid_only'`` is the paper's labelling (s+ in V(c), s- not in V(c)): a negative is a
    candidate that fails the validity rule and nothing else (no longer-class, inflated or long noisy
    demonstrations), and every demonstration, of any class, may be a positive (``positive_length_ratio``
    is not used; ``positive_margin`` still is). The candidates and the random draws are the same.
    """
    if c.negatives not in ("quality", "invalid_only"):
        raise ConfigError(f"slalom.models.<critic>.negatives must be 'quality' or 'invalid_only', got {c.negatives!r}")
    quality = c.negatives == "quality"
    space = task_space(s.task)
    C, D = len(split.ctx), space.dim
    interior = (~space.pin(split.ctx.start, split.ctx.goal).mask).double()
    by_ctx = [torch.nonzero(split.ci == b).flatten() for b in range(C)]
    has = torch.tensor([len(ix) > 0 for ix in by_ctx])
    P, Q, n = c.positives_per_context, c.negatives_per_context, c.candidates_per_context
    pos_all, neg_all, keep = [], [], []
    for b in range(C):
        ix = by_ctx[b]
        if len(ix) == 0:
            continue
        demos = split.states[ix]
        short = split.length[ix] <= c.positive_length_ratio * split.shortest[b]
        if not quality:
            short = torch.ones_like(short)
        one = split.ctx[torch.full((n,), b)]
        pick = torch.as_tensor(rng.integers(0, len(ix), n))
        kind = rng.integers(0, 4, n)
        scale = torch.as_tensor(rng.choice(np.asarray(list(c.noise_scales)), n))[:, None]
        noise = torch.as_tensor(rng.normal(0, 1, (n, D))) * interior
        base = demos[pick].clone()
        t = torch.as_tensor(rng.uniform(0.2, 0.8, (n, 1)))
        other = demos[torch.as_tensor(rng.integers(0, len(ix), n))]
        mixed = t * base + (1 - t) * other
        k_obs = int(one.n_obstacles[0])
        codes = torch.as_tensor(rng.integers(0, 1 << k_obs, n))
        inits = space.encode(class_init_paths(one, codes, s.task.n_waypoints, s.planner.init_offset))
        infl = torch.as_tensor(rng.uniform(*c.inflate, (n, 1)))
        cands = torch.where(torch.as_tensor(kind == 0)[:, None], base + scale * noise,
                torch.where(torch.as_tensor(kind == 1)[:, None], mixed + 0.3 * scale * noise,
                torch.where(torch.as_tensor(kind == 2)[:, None], inits + 0.3 * scale * noise, base * infl)))
        wp = space.decode(cands)
        clr = clearances(wp, one).flatten(1).amin(1)
        valid = clr >= s.task.clearance
        length = path_length(wp)
        from_short = short[pick]
        inflated = torch.as_tensor(kind == 3) & (length >= (1 + c.quality_gap) * split.length[ix][pick])
        negative = ~valid | inflated | (torch.as_tensor(kind == 0) & ~from_short & (scale[:, 0] <= min(c.noise_scales)))
        if not quality:
            negative = ~valid
        # Positives: the short demonstrations themselves plus small noise.
        pd = demos[short]
        pj = torch.as_tensor(rng.integers(0, len(pd), 4 * P))
        pc = pd[pj] + c.pos_noise * torch.as_tensor(rng.normal(0, 1, (4 * P, D))) * interior
        pv = clearances(space.decode(pc), split.ctx[torch.full((4 * P,), b)]).flatten(1).amin(1) >= s.task.clearance + c.positive_margin
        longer = demos[~short]
        neg_pool = torch.cat((cands[negative], longer)) if len(longer) else cands[negative]
        if pv.sum() == 0 or len(neg_pool) == 0:
            continue
        pos_all.append(pc[pv][torch.as_tensor(rng.integers(0, int(pv.sum()), P))])
        neg_all.append(neg_pool[torch.as_tensor(rng.integers(0, len(neg_pool), Q))])
        keep.append(b)
    if not keep:
        raise ConfigError(f"the critic has no training pairs: no context has both a positive and a negative. Positives "
                          f"must clear every obstacle by clearance + positive_margin = {s.task.clearance + c.positive_margin}, "
                          f"but demonstrations only clear by about slalom.planner.margin = {s.planner.margin}; lower "
                          f"slalom.methods.critic.positive_margin")
    keep = torch.as_tensor(keep, dtype=torch.long)
    return {"features": split.feats[keep], "contexts": keep, "positives": torch.stack(pos_all).float(),
            "negatives": torch.stack(neg_all).float(), "dropped_contexts": int(C - len(keep)),
            "contexts_without_demos": int((~has).sum())}


def build_critic(c, s):
    if c.type == "comp_critic":
        return CompositionalCritic(hidden=c.hidden, depth=c.depth, reach=c.reach, scale=c.scale,
                                   quality_hidden=c.quality_hidden, max_radius=c.max_radius, **_space_kwargs(s))
    return MLPCritic(hidden=c.hidden, depth=c.depth, **_space_kwargs(s))


def train_critic(name: str, s, data, out_dir, settler=None):
    """The margin critic ``slalom.models.<name>`` (flat or compositional); with ``hard_negatives``,
    every ``hard_every`` steps ``settler(critic)`` (its ``mining_method`` on the current critic)
    settles ``hard_contexts`` training contexts, and each result that is invalid, or valid but longer
    than ``positive_length_ratio`` x the shortest demonstration, becomes a negative of its context
    (the operator's own failure modes)."""
    tr, ho = Split(data, "train"), Split(data, "heldout")
    c = s.models[name]
    rng = np.random.default_rng(np.random.SeedSequence(s.train_seed, spawn_key=(0xC217,)))
    pairs, held = critic_pairs(tr, s, rng, c), critic_pairs(ho, s, rng, c)
    torch.manual_seed(s.train_seed)
    model = build_critic(c, s)
    kept = pairs["contexts"]
    space = task_space(s.task)

    def mine(critic, idx, gen):
        ctx = tr.ctx[kept[idx]]
        states = settler(critic)(ctx, gen).info["state"]
        wp = space.decode(states)
        bad = ~is_valid(wp, ctx, s.task.clearance)
        if c.negatives == "quality":      # 'invalid_only': a valid settled path is never a negative, however long
            bad = bad | (path_length(wp) > c.positive_length_ratio * tr.shortest[kept[idx]])
        return states, bad

    loss, hard = margin_critic_objective(model, pairs, c, c.batch_size, mine if settler is not None else None,
                                         slot="random")

    def evaluate():
        return {"ranking_accuracy": ranking_accuracy(model, held), "last_mined_bad": hard["mined"]}

    return _fit(model, name, s, loss, evaluate, out_dir, extra_state=hard, mining=_mining_record(c, settler))


def _mining_record(c, settler):
    """What a critic's mined negatives depend on beyond its own block: ``settler.record`` (the mining
    method's spec and operator), recorded in its checkpoint so a changed mining method is not reused."""
    return getattr(settler, "record", None) if c.hard_negatives else None


def load_or_train(method: str, s, data, out_dir, settler=None) -> tuple[torch.nn.Module, dict]:
    """Reuse ``out_dir/checkpoints/last.pt`` when it finished under the same config; else train
    ``slalom.models.<method>``."""
    out_dir = Path(out_dir)
    ckpt = out_dir / "checkpoints" / "last.pt"
    kind = s.models[method].type
    if kind not in MODEL_CLASSES:
        raise ConfigError(f"slalom.models.{method}.type must be one of {sorted(MODEL_CLASSES)}, got {kind!r}")
    if ckpt.exists():
        model_cls = MODEL_CLASSES[kind]
        payload = read_checkpoint(ckpt, model_cls.kind)      # a damaged or foreign file: one line
        if not payload.get("meta", {}).get("final"):
            raise CheckpointError(f"{ckpt} is an unfinished {method} run; delete it or point slalom.models_dir elsewhere")
        probe = _cfg(s, method, payload["hparams"], _mining_record(s.models[method], settler)
                     if kind in CRITIC_TYPES else None)
        changed = _config_changes(payload["config"], OmegaConf.to_container(probe, resolve=True))
        if changed:
            raise CheckpointError(f"{ckpt} was trained with a different config ({'; '.join(changed)}); "
                                  f"delete it or point slalom.models_dir elsewhere")
        model, _ = load_model(ckpt, payload["kind"], classes={payload["model_class"]: model_cls})
        metrics = json.loads((out_dir / "train_metrics.json").read_text()) if (out_dir / "train_metrics.json").exists() else {}
        return model, {**metrics, "reused": True}
    if kind in CRITIC_TYPES:
        return train_critic(method, s, data, out_dir, settler=settler)
    return train_demonstration_model(method, s, data, out_dir)
