"""Checkpoints that carry their resolved config, written atomically and validated on load.

A checkpoint is a dict: {format, kind, model_class, hparams, state_dict, config, meta, trainer}.
``load_model`` rebuilds the model from the checkpoint alone and checks it against what the
caller expects (kind, state dimension), so a wrong file gives a clear ``CheckpointError``; so does
a damaged one (a missing entry, or weights holding NaN or inf).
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
REQUIRED_KEYS = ("kind", "model_class", "hparams", "state_dict", "config", "meta")


def save_checkpoint(path, model, config: dict, meta: dict, trainer_state: dict | None = None) -> Path:
    """Write to ``path`` atomically: a temp file in the same directory (named for this process and
    call, so concurrent writers never share one), then os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "kind": model.kind, "model_class": type(model).__name__,
               "hparams": dict(model.hparams), "state_dict": model.state_dict(), "config": config,
               "meta": meta, "trainer": trainer_state}
    # A temporary name unique to this process (and call), so two writers never share one.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp")
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def read_checkpoint(path, kind: str) -> dict:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{kind} checkpoint not found: {path}. Train one with "
                              f"`{TRAIN_HINT.get(kind, 'python eval/evaluate.py experiment=slalom')}` and pass its checkpoints/last.pt")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # not a torch file, truncated, ...
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(err).__name__}: {' '.join(str(err).split())})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a settling checkpoint (format {payload.get('format') if isinstance(payload, dict) else type(payload).__name__!r})")
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise CheckpointError(f"{path} is a damaged checkpoint: it has no {', '.join(repr(k) for k in missing)} "
                              f"entr{'y' if len(missing) == 1 else 'ies'}; {_retrain(kind)}")
    if payload["kind"] != kind:
        raise CheckpointError(f"{path} holds a {payload['kind']}, but a {kind} was expected")
    if not isinstance(payload["state_dict"], dict) or not isinstance(payload["hparams"], dict):
        raise CheckpointError(f"{path} is a damaged checkpoint: its state_dict or hparams is not a dict; {_retrain(kind)}")
    check_finite(payload["state_dict"], path, kind)
    return payload


def check_finite(state_dict: dict, path, kind: str) -> None:
    """CheckpointError naming the first tensor of ``state_dict`` that holds a NaN or an inf."""
    for name, t in state_dict.items():
        if isinstance(t, torch.Tensor) and t.is_floating_point() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise CheckpointError(f"{path}: weight {name!r} holds {bad} non-finite value(s) of {t.numel()}; "
                                  f"the model is unusable; {_retrain(kind)}")


def _retrain(kind: str) -> str:
    return f"retrain it with `{TRAIN_HINT.get(kind, 'python eval/evaluate.py experiment=slalom')}`"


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
