"""Checkpoints that carry their model's config, written atomically and validated on load.

A checkpoint is a dict: {format, model, state_dict, config, meta, trainer}. ``model`` is the model's
resolved config, ``_target_`` included, so ``load_model`` rebuilds the model from the checkpoint alone and
checks it against what the caller expects (a base class), so a wrong file gives a clear ``CheckpointError``;
so does a damaged one (a missing entry, or weights holding NaN or inf). ``config`` is the record the model was
trained under (its reuse key).

A checkpoint is data, because researchers share them. ``save_checkpoint`` writes only tensors, numbers,
strings, booleans, None, lists, tuples and dicts (anything else is refused before the file is written), and
every read passes ``weights_only=True``, so unpickling one can run no code whatever torch's default is. A file
holding any other object is refused with the command that retrains it; no converter unpickles it. The model is
built by ``settling.models.registry`` and only when every ``_target_`` in its config names a model class of
this package: Hydra's ``instantiate``, which calls whatever a config names, never sees a loaded config.
"""
from __future__ import annotations

import re
from pathlib import Path

import torch

from settling.errors import CheckpointError
from settling.io import save_tensors
from settling.models.registry import build_from_checkpoint_config, check_model_config

FORMAT = "settling-checkpoint-v2"
REQUIRED_KEYS = ("model", "state_dict", "config", "meta")
HINT = "train one with `python train/train.py task=<task> model=<model>`, or let the experiment train it"
RETRAIN = ("retrain it: `python train/train.py task=<task> model=<model>` for a training run, or delete the model's "
           "folder under models_dir and rerun the experiment, which trains it")
DATA = (type(None), bool, int, float, str, torch.Tensor)


def check_data(obj, where: str = "checkpoint") -> None:
    """CheckpointError naming the first entry of ``obj`` that is not data: a tensor, number, string, bool, None,
    or a list, tuple or dict (str or int keys) of them. What passes loads with ``weights_only=True``."""
    if isinstance(obj, DATA):
        return
    if isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            check_data(v, f"{where}[{i}]")
        return
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not isinstance(k, (str, int)):
                raise CheckpointError(f"{where} has a key of type {type(k).__name__} ({k!r}); a checkpoint holds "
                                      f"only string or integer keys")
            check_data(v, f"{where}.{k}")
        return
    raise CheckpointError(f"{where} is a {type(obj).__module__}.{type(obj).__qualname__}; a checkpoint holds only "
                          f"tensors, numbers, strings, lists and dicts, so it is not written")


def load_data(path, what: str = "checkpoint"):
    """``torch.load(path, weights_only=True)`` on the CPU: data only, never code. A file holding another object is
    one CheckpointError line saying so."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # not a torch file, truncated, or an object that is not data
        text = " ".join(str(err).split())
        found = re.search(r"GLOBAL ([\w.]+)", text)             # torch names the first object it refused
        if found:
            raise CheckpointError(f"{path} holds the Python object {found.group(1)!r}, not only tensors, numbers, "
                                  f"strings, lists and dicts, and is not loaded (unpickling it could run code); "
                                  f"{RETRAIN}") from None
        reason = re.search(r"WeightsUnpickler error: (.*?) Check the documentation", text)
        raise CheckpointError(f"{path} is not a readable {what} ({type(err).__name__}: "
                              f"{(reason.group(1) if reason else text)[:300]}); {RETRAIN}") from None


def save_checkpoint(path, model, model_config: dict, config: dict, meta: dict, trainer_state: dict | None = None) -> Path:
    """Write to ``path`` atomically (``settling.io.save_tensors``: a temp file named for this process and call, so
    concurrent writers never share one, then os.replace), after ``check_data``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "model": model_config, "state_dict": dict(model.state_dict()), "config": config,
               "meta": meta, "trainer": trainer_state}
    check_data(payload)
    save_tensors(payload, path)
    return path


def read_checkpoint(path) -> dict:
    """The checkpoint's payload, or one ``CheckpointError`` line saying what is wrong with the file."""
    path = Path(path)
    if path.is_dir():
        path = path / "checkpoints" / "last.pt"
    if not path.exists():
        raise CheckpointError(f"checkpoint not found: {path}; {HINT}")
    payload = load_data(path)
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


def check_checkpoint(path, expect: type | None = None, *, space: dict | None = None) -> dict:
    """The payload of a checkpoint that ``load_model`` will accept, checked without building anything: data only,
    every ``_target_`` a model class of this package, of class ``expect`` and on the state space ``space``."""
    payload = read_checkpoint(path)
    cfg = payload["model"]
    check_model_config(cfg, f"{path}: model", expect)
    if space is not None and cfg.get("space") != space:
        raise CheckpointError(f"{path} was trained on the state space {cfg.get('space')}, but the evaluation uses "
                              f"{space}")
    return payload


def load_model(path, expect: type | None = None, *, space: dict | None = None):
    """(model in eval mode, payload). ``expect``: a class the model must be an instance of (a critic:
    ``Energy``); ``space``: the state space's spec the evaluation uses, which must match the model's."""
    payload = check_checkpoint(path, expect, space=space)
    model = build_from_checkpoint_config(payload["model"], f"{path}: model", expect)
    try:
        model.load_state_dict(payload["state_dict"])
    except Exception as err:
        # torch's message starts with a bare header line; the missing / mismatched keys follow it.
        raise CheckpointError(f"{path}: the weights do not match the model config it carries "
                              f"({' '.join(str(err).split())[:300]})") from None
    model.eval()
    return model, payload
