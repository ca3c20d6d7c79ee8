"""Checkpoints that carry their resolved config, written atomically and validated on load.

A checkpoint is a dict: {format, kind, model_class, hparams, state_dict, config, meta, trainer}.
``load_model`` rebuilds the model from the checkpoint alone and checks it against what the
caller expects (kind, state dimension), so a wrong file gives a clear ``CheckpointError``.
"""
from __future__ import annotations

import os
from pathlib import Path

import torch

from settling.errors import CheckpointError
from settling.learning.models import MLPCritic, MLPProposal

FORMAT = "settling-checkpoint-v1"
MODEL_CLASSES = {"MLPProposal": MLPProposal, "MLPCritic": MLPCritic}
TRAIN_HINT = {"proposal": "python train/proposal.py", "critic": "python train/critic.py"}


def save_checkpoint(path, model, config: dict, meta: dict, trainer_state: dict | None = None) -> Path:
    """Write to ``path`` atomically: a temp file in the same directory, then os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "kind": model.kind, "model_class": type(model).__name__,
               "hparams": dict(model.hparams), "state_dict": model.state_dict(), "config": config,
               "meta": meta, "trainer": trainer_state}
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def read_checkpoint(path, kind: str) -> dict:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{kind} checkpoint not found: {path}. Train one with "
                              f"`{TRAIN_HINT.get(kind, 'python eval/evaluate.py experiment=slalom')}` and pass its checkpoints/last.pt")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # not a torch file, truncated, ...
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(err).__name__}: {err})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a settling checkpoint (format {payload.get('format') if isinstance(payload, dict) else type(payload).__name__!r})")
    if payload["kind"] != kind:
        raise CheckpointError(f"{path} holds a {payload['kind']}, but a {kind} was expected")
    return payload


def load_model(path, kind: str, *, state: str | None = None, classes: dict | None = None):
    """(model, payload). ``state`` is the evaluation's state parameterisation, which must match.
    ``classes`` adds {class name: class} to the models this can rebuild."""
    payload = read_checkpoint(path, kind)
    cls = {**MODEL_CLASSES, **(classes or {})}.get(payload["model_class"])
    if cls is None:
        raise CheckpointError(f"{path}: unknown model class {payload['model_class']!r}")
    if state is not None and payload["hparams"].get("state") != state:
        raise CheckpointError(f"{path} was trained on state '{payload['hparams'].get('state')}', but the evaluation "
                              f"uses operator.state={state}")
    try:
        model = cls(**payload["hparams"])
        model.load_state_dict(payload["state_dict"])
    except (TypeError, RuntimeError) as err:
        # torch's message starts with a bare header line; the missing / mismatched keys follow it.
        raise CheckpointError(f"{path}: state_dict does not match its config ({' '.join(str(err).split())})") from None
    model.eval()
    return model, payload
