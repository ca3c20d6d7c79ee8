"""Checkpoints that carry their model's config, written atomically and validated on load.

A checkpoint is a dict: {format, model, state_dict, config, meta, trainer}. ``model`` is the model's
resolved config, ``_target_`` included, so ``load_model`` rebuilds the model from the checkpoint alone
(``hydra.utils.instantiate``: no name map) and checks it against what the caller expects (a base class),
so a wrong file gives a clear ``CheckpointError``; so does a damaged one (a missing entry, or weights
holding NaN or inf). ``config`` is the record the model was trained under (its reuse key).
"""
from __future__ import annotations

import os
from pathlib import Path

import torch
from hydra.utils import instantiate

from settling.errors import CheckpointError

FORMAT = "settling-checkpoint-v2"
REQUIRED_KEYS = ("model", "state_dict", "config", "meta")
HINT = "train one with `python train/train.py task=<task> model=<model>`, or let the experiment train it"


def save_checkpoint(path, model, model_config: dict, config: dict, meta: dict, trainer_state: dict | None = None) -> Path:
    """Write to ``path`` atomically: a temp file in the same directory (named for this process and
    call, so concurrent writers never share one), then os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "model": model_config, "state_dict": model.state_dict(), "config": config,
               "meta": meta, "trainer": trainer_state}
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp")
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def read_checkpoint(path) -> dict:
    """The checkpoint's payload, or one ``CheckpointError`` line saying what is wrong with the file."""
    path = Path(path)
    if path.is_dir():
        path = path / "checkpoints" / "last.pt"
    if not path.exists():
        raise CheckpointError(f"checkpoint not found: {path}; {HINT}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # not a torch file, truncated, ...
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(err).__name__}: "
                              f"{' '.join(str(err).split())})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(f"{path} is not a settling checkpoint of this version (format {got!r}); {HINT}")
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise CheckpointError(f"{path} is a damaged checkpoint: it has no {', '.join(repr(k) for k in missing)} "
                              f"entr{'y' if len(missing) == 1 else 'ies'}; {HINT}")
    if not isinstance(payload["state_dict"], dict) or not isinstance(payload["model"], dict):
        raise CheckpointError(f"{path} is a damaged checkpoint: its state_dict or model config is not a dict; {HINT}")
    check_finite(payload["state_dict"], path)
    return payload


def check_finite(state_dict: dict, path) -> None:
    """CheckpointError naming the first tensor of ``state_dict`` that holds a NaN or an inf."""
    for name, t in state_dict.items():
        if isinstance(t, torch.Tensor) and t.is_floating_point() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise CheckpointError(f"{path}: weight {name!r} holds {bad} non-finite value(s) of {t.numel()}; "
                                  f"the model is unusable; {HINT}")


def load_model(path, expect: type | None = None, *, space: dict | None = None):
    """(model in eval mode, payload). ``expect``: a class the model must be an instance of (a critic:
    ``Energy``); ``space``: the state space's spec the evaluation uses, which must match the model's."""
    payload = read_checkpoint(path)
    cfg = payload["model"]
    if space is not None and cfg.get("space") != space:
        raise CheckpointError(f"{path} was trained on the state space {cfg.get('space')}, but the evaluation uses "
                              f"{space}")
    try:
        model = instantiate(cfg)
        model.load_state_dict(payload["state_dict"])
    except Exception as err:
        # torch's message starts with a bare header line; the missing / mismatched keys follow it.
        raise CheckpointError(f"{path}: the weights do not match the model config it carries "
                              f"({' '.join(str(err).split())[:300]})") from None
    if expect is not None and not isinstance(model, expect):
        raise CheckpointError(f"{path} holds a {type(model).__name__}, but a {expect.__name__} was expected")
    model.eval()
    return model, payload
