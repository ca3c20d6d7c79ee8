"""Training the learned proposal (squared loss) and the energy critic (margin loss, paper section 6).

``train(cfg, out_dir)`` trains whichever model the config names (``train/train.py model=...``):
``train_proposal`` (squared loss), ``train_critic`` (the margin loss, ``settling.learning.critic``),
or ``train_demonstration_model`` (the MDN, the DDPM and IBC). Tests call them directly. Every one
runs through the one loop ``settling.learning.loop.fit``.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch
from hydra.utils import get_class, instantiate
from omegaconf import OmegaConf

from settling import plots
from settling.data import check_data_config, load_or_build, proposal_demonstrations, training_contexts
from settling.errors import require
from settling.learning.critic import margin_critic_objective
from settling.learning.loop import check_trainer_config, fit
from settling.learning.losses import ranking_accuracy
from settling.learning.trainers import train_on_demonstrations
from settling.methods.settling import Settling, operator_config
from settling.resources import require_memory
from settling.states import make_state_space
from settling.tasks.geometric import (
    NOMINAL_CENTRES,
    ConditionalMean,
    GeometricContext,
    custom_contexts,
    is_valid,
)


def check_train_config(cfg) -> None:
    """Value checks of a training config, each naming its key (run before anything is built)."""
    check_data_config(cfg.data)
    check_trainer_config(cfg.trainer)
    m = cfg.model
    if m is not None:
        for key in ("hidden", "depth", "components"):
            if key in m:
                require(m[key] >= (0 if key == "depth" else 1), f"model.{key}", ">= 0" if key == "depth" else ">= 1",
                        m[key])
        # Activations of one batch: (batch x hidden) float32 per layer, forward and backward, a few copies.
        width = int(m.get("hidden", 128)) * max(1, int(m.get("depth", 3)))
        require_memory("trainer.batch_size", cfg.trainer.batch_size, cfg.trainer.batch_size * width * 4 * 8)
    if "critic" in cfg:
        c = cfg.critic
        require(c.margin > 0, "critic.margin", "> 0", c.margin)
        for key in ("energy_reg", "grad_reg"):
            require(c[key] >= 0, f"critic.{key}", ">= 0", c[key])
        require(0 <= c.hard_fraction <= 1, "critic.hard_fraction", "in [0, 1]", c.hard_fraction)
        for key in ("hard_every", "hard_contexts"):
            require(c[key] >= 1, f"critic.{key}", ">= 1", c[key])


def train_proposal(cfg, out_dir) -> dict:
    check_train_config(cfg)
    data = load_or_build(cfg.data, "proposal")
    torch.manual_seed(cfg.seed)   # the initial weights depend on the seed alone, not on earlier draws
    model = instantiate(cfg.model, state=cfg.data.state)
    tr, ho = data["train"], data["heldout"]
    feats, targets = tr["features"].float(), tr["targets"].float()
    target_mean = targets.mean(0)

    def batch_loss(gen):
        idx = torch.randint(0, len(feats), (cfg.trainer.batch_size,), generator=gen)
        pred = model(feats[idx])
        return (pred - targets[idx]).pow(2).sum(1).mean(), {}

    def evaluate():
        with torch.no_grad():
            f = (ho or tr)["features"].float()
            pred = model(f)
            out = {"mse": float((pred - (ho or tr)["targets"].float()).pow(2).sum(1).mean()),
                   # The analytic conditional mean of the two designated modes, in state space.
                   "dist_to_conditional_mean": float((pred - target_mean).norm(dim=1).mean())}
        return out

    def figures():
        ctx = training_contexts(cfg.data, 6)
        with torch.no_grad():
            paths = model.space.decode(model(ctx.features().float()).double())
        return {"proposal_paths": plots.context_grid(ctx, {"mlp proposal": paths})}

    return fit(model, batch_loss, cfg, Path(out_dir), evaluate=evaluate, figures=figures,
               meta={"kind": "proposal", "state": cfg.data.state, "state_dim": model.state_dim})


# --- critic --------------------------------------------------------------------------------------
def train_critic(cfg, out_dir) -> dict:
    check_train_config(cfg)
    lc = cfg.critic
    data = load_or_build(cfg.data, "critic")
    torch.manual_seed(cfg.seed)   # the initial weights depend on the seed alone, not on earlier draws
    model = instantiate(cfg.model, state=cfg.data.state)
    tr, ho = data["train"], data["heldout"]

    def mine(critic, idx, gen):
        ctx = _train_ctx(tr, idx)
        # The same Settling method as at evaluation, its tie-break drawn from the training generator.
        op = replace(operator_config(cfg), tie_break="generator")
        out = Settling(_space(cfg), ConditionalMean(_space(cfg)), critic, op)(ctx, gen)
        return out.info["state"], ~is_valid(out.paths, ctx)

    batch_loss, hard = margin_critic_objective(model, tr, lc, cfg.trainer.batch_size, mine, slot="first")

    def evaluate():
        return {"ranking_accuracy": ranking_accuracy(model, ho or tr)}

    def figures():
        space = _space(cfg)
        nominal = custom_contexts([NOMINAL_CENTRES])
        ctx = _train_ctx(tr, torch.arange(6))
        op = replace(operator_config(cfg), tie_break="generator")
        wp = Settling(space, ConditionalMean(space), model, op)(ctx, torch.Generator().manual_seed(0)).paths
        return {"landscape": plots.landscape_slices({"critic": model}, nominal, space),
                "settled_under_critic": plots.context_grid(ctx, {"settled (critic)": wp.detach()})}

    return fit(model, batch_loss, cfg, Path(out_dir), evaluate=evaluate, figures=figures, extra_state=hard,
               meta={"kind": "critic", "state": cfg.data.state, "state_dim": model.state_dim,
                     "dropped_contexts": tr["dropped_contexts"],
                     "candidate_valid_fraction": tr["candidate_valid_fraction"]})


def _space(cfg):
    return make_state_space(cfg.data.state)


def _train_ctx(split: dict, idx: torch.Tensor):
    return GeometricContext(split["centres"][idx].double(), -(1 + idx).to(torch.int64))


# --- the MDN, the DDPM and IBC on the paper's task -------------------------------------------------------
def train_demonstration_model(cfg, out_dir) -> dict:
    """Fit ``cfg.model`` (an MDN, a DDPM or an IBC energy) to the proposal's demonstrations."""
    check_train_config(cfg)
    tr, ho = proposal_demonstrations(cfg.data)
    m = OmegaConf.create({"batch_size": cfg.trainer.batch_size, **OmegaConf.to_container(cfg.loss, resolve=True)})
    _, result = train_on_demonstrations(lambda: instantiate(cfg.model, state=cfg.data.state), tr, ho, m, cfg.seed,
                                        cfg, out_dir, {"state": cfg.data.state})
    return result


def train(cfg, out_dir) -> dict:
    """Train whichever model ``cfg.model`` names: the one function behind every training entry point."""
    kind = getattr(get_class(cfg.model._target_), "kind", None)
    if kind == "proposal":
        return train_proposal(cfg, out_dir)
    if kind == "critic":
        return train_critic(cfg, out_dir)
    return train_demonstration_model(cfg, out_dir)
