"""Training every demonstration-fitted model the same way, whatever the task.

``train_on_demonstrations(build, train, heldout, m, seed, fit_cfg, out_dir, meta)`` builds a
model (``build()``, after seeding), fits it to ``train`` (a ``settling.tasks.base.Demonstrations``)
with the loss of its ``kind`` ('proposal': squared loss, 'mdn': NLL, 'ddpm': epsilon-MSE, 'ibc':
InfoNCE) through the one loop ``settling.learning.loop.fit`` (Adam, resume, TensorBoard, atomic
checkpoints), and scores it on ``heldout``. ``m`` holds the batch size and the loss's settings.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import torch

from settling.learning.loop import _option, fit  # _option: a key the paper task's model configs lack
from settling.learning.losses import info_nce, squared_loss
from settling.learning.models import DDPM, IBCEnergy, MDNProposal, MLPProposal
from settling.tasks.base import Demonstrations

KINDS = ("mse", "mdn", "ddpm", "ibc")              # the names the slalom config gives them
DEMONSTRATION_KINDS = ("proposal", "mdn", "ddpm", "ibc")   # model.kind of each


def build_model(kind: str, m, space_kw: dict) -> torch.nn.Module:
    enc = {"encoder": _option(m, "encoder", "flat"), "encoder_width": _option(m, "encoder_width", 64)}
    if kind == "mse":
        return MLPProposal(hidden=m.hidden, depth=m.depth, **enc, **space_kw)
    if kind == "mdn":
        return MDNProposal(components=m.components, hidden=m.hidden, depth=m.depth, sigma_min=m.sigma_min, **enc,
                           **space_kw)
    if kind == "ddpm":
        return DDPM(steps=m.diffusion_steps, hidden=m.hidden, depth=m.depth, **enc, **space_kw)
    if kind == "ibc":
        return IBCEnergy(hidden=m.hidden, depth=m.depth, **enc, **space_kw)
    raise ValueError(f"unknown demonstration model kind {kind!r}; one of {KINDS}")


def objective(model, tr: Demonstrations, ho: Demonstrations, m):
    """(loss(gen) -> (loss, logs), evaluate() -> logs) of the model's kind on the train / held-out demonstrations."""
    f_tr, f_ho = tr.features, ho.features
    kind = model.kind
    if kind not in DEMONSTRATION_KINDS:
        raise ValueError(f"a {kind} model is not fitted to demonstrations; one of {DEMONSTRATION_KINDS}")
    if kind == "proposal":
        targets = tr.states.float()

        def loss(gen):
            i = torch.randint(0, len(tr), (m.batch_size,), generator=gen)
            return squared_loss(model(f_tr[tr.context[i]]), targets[i]), {}

        def evaluate():
            with torch.no_grad():
                return {"mse": float(squared_loss(model(f_ho[ho.context]), ho.states.float()))}
        return loss, evaluate

    model.set_normaliser(tr.states)
    z = model.to_z(tr.states)
    if kind == "mdn":
        def loss(gen):
            i = torch.randint(0, len(tr), (m.batch_size,), generator=gen)
            return model.nll(f_tr[tr.context[i]], z[i]).mean(), {}

        def evaluate():
            with torch.no_grad():
                return {"nll": float(model.nll(f_ho[ho.context], model.to_z(ho.states)).mean())}
        return loss, evaluate
    if kind == "ddpm":
        def loss(gen):
            i = torch.randint(0, len(tr), (m.batch_size,), generator=gen)
            return model.loss(f_tr[tr.context[i]], z[i], gen), {}

        def evaluate():
            with torch.no_grad():
                g = torch.Generator().manual_seed(0)
                return {"eps_mse": float(model.loss(f_ho[ho.context], model.to_z(ho.states), g))}
        return loss, evaluate
    nce_kw = dict(negatives=m.negatives, langevin_fraction=m.langevin_fraction, langevin_steps=m.langevin_steps,
                  langevin_step_size=m.langevin_step_size, langevin_noise=m.langevin_noise,
                  near_fraction=_option(m, "near_fraction", 0.0), near_sigma=_option(m, "near_sigma", 0.1))

    def loss(gen):
        i = torch.randint(0, len(tr), (m.batch_size,), generator=gen)
        nce, _ = info_nce(model, f_tr[tr.context[i]], z[i], gen, **nce_kw)
        return nce, {}

    def evaluate():
        g = torch.Generator().manual_seed(0)
        nce, logits = info_nce(model, f_ho[ho.context], model.to_z(ho.states), g, **nce_kw)
        return {"info_nce": float(nce.detach()), "top1": float((logits.argmax(1) == 0).float().mean())}
    return loss, evaluate


def train_on_demonstrations(build: Callable[[], torch.nn.Module], train: Demonstrations, heldout: Demonstrations,
                            m, seed: int, fit_cfg, out_dir, meta: dict) -> tuple[torch.nn.Module, dict]:
    """Fit ``build()`` to the demonstrations; returns (model in eval mode, train metrics).
    ``fit_cfg`` is the config ``fit`` records, or a function of the model that makes it."""
    torch.manual_seed(seed)            # the initial weights depend on the seed alone
    model = build()
    loss, evaluate = objective(model, train, heldout, m)
    torch.manual_seed(seed)
    result = fit(model, loss, fit_cfg(model) if callable(fit_cfg) else fit_cfg, Path(out_dir), evaluate=evaluate, figures=lambda: {},
                 meta={"kind": model.kind, "state_dim": model.state_dim, **meta})
    model.eval()
    return model, result
