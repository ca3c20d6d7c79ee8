"""The one trainer and the one ``load_or_train``, for every model and every task.

    model, result = train_model(name, spec, task, out_dir, seed=...)
    model, result = load_or_train(name, spec, task, models_dir, seed=...)

A ``ModelSpec`` is a learned component of an experiment: the model's config (``_target_`` and sizes),
its ``TrainerConfig``, its hard-negative ``MiningConfig`` (critics) and an optional checkpoint to use
instead of training. The trainer builds the model with the task's ``model_kwargs``, takes the
training data the model's class asks for (``model.data``), and runs the one loop ``fit`` on
``model.loss(train.batch(...))``, scored by ``model.score(heldout)``: no branch on what the model is.

A trained model is reused when its checkpoint's record (``reuse_record``: the model, the training
settings that change the weights, the seed, the task's config, and the mining method with the records
of the models it uses) equals the current one; an unfinished run with the same record is resumed;
a different record is refused with the keys that differ.
"""
from __future__ import annotations

import inspect
import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Optional

import torch
from hydra.utils import get_class, instantiate

from settling.config import join, suggest
from settling.errors import CheckpointError, ConfigError
from settling.learning.checkpoints import load_model, read_checkpoint
from settling.learning.loop import LOGGING_KEYS, TrainerConfig, config_changes, fit
from settling.logs import get_logger
from settling.resources import require_memory
from settling.tasks.base import MiningConfig

log = get_logger(__name__)


@dataclass
class ModelSpec:
    """A learned component of an experiment: what it is, how it trains, and where it may come from."""

    model: Any = None                    # the model's config: _target_ and its sizes (configs/model/)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    mining: MiningConfig = field(default_factory=MiningConfig)   # hard negatives (critics); method null: none
    checkpoint: Optional[str] = None     # a trained checkpoint (or a training run's directory) used instead

    def __post_init__(self):
        if not isinstance(self.model, dict) or "_target_" not in self.model:
            raise ConfigError(f"model must be a model config with a _target_ (configs/model/), got {self.model!r}")


def model_class(spec: ModelSpec, key: str) -> type:
    try:
        return get_class(spec.model["_target_"])
    except Exception as err:      # Hydra wraps the import error
        raise ConfigError(f"{join(key, 'model._target_')} {spec.model['_target_']!r} cannot be imported: "
                          f"{' '.join(str(err).split())[:200]}") from None


def build_model(spec: ModelSpec, task, key: str):
    """(model, its resolved config): the spec's model built with the task's ``model_kwargs``. A bad size or
    an unknown key is one ConfigError naming ``<key>.model.<name>``."""
    cfg = {**spec.model, **task.model_kwargs()}
    params = inspect.signature(model_class(spec, key)).parameters
    if not any(p.kind == p.VAR_KEYWORD for p in params.values()):
        known = [p for p in params if p not in ("self", "space", "features")]
        for k in spec.model:
            if k != "_target_" and k not in params:
                raise ConfigError(f"unknown config key {join(key, 'model', k)!r}{suggest(k, known)}; "
                                  f"{spec.model['_target_'].rsplit('.', 1)[-1]} takes {known}")
    try:
        model = instantiate(cfg)
    except Exception as err:
        cause = err.__cause__ or err
        text = " ".join(str(cause).split())
        if isinstance(cause, ConfigError):
            raise ConfigError(f"{join(key, 'model', text)}") from None
        raise ConfigError(f"{join(key, 'model')}: {text[:300]}") from None
    # Activations of one batch: (batch x hidden) float32 per layer, forward and backward, a few copies.
    width = int(cfg.get("hidden", 128)) * max(1, int(cfg.get("depth", 3)))
    batch = spec.trainer.batch_size
    require_memory(join(key, "trainer.batch_size"), batch, batch * width * 4 * 8)
    return model, cfg


def reuse_record(spec: ModelSpec, task, seed: int, model_cfg: dict, mining: Optional[dict] = None) -> dict:
    """Everything a trained model depends on, and nothing that only changes how its training is logged."""
    trainer = {k: v for k, v in asdict(spec.trainer).items() if k not in LOGGING_KEYS}
    data = get_class(model_cfg["_target_"]).data
    return {"model": model_cfg, "trainer": trainer, "seed": int(seed), "task": task.record(data),
            "mining": None if spec.mining.method is None else {**asdict(spec.mining), **(mining or {})}}


def train_model(name: str, spec: ModelSpec, task, out_dir, *, seed: int, key: str | None = None,
                miner: Optional[Callable] = None, mining: Optional[dict] = None, dir_key: str = "hydra.run.dir"):
    """Fit the spec's model on the task's training data into ``out_dir``; returns (model in eval mode, result).

    ``miner(model) -> mine(idx, generator)`` settles training contexts on the current critic (hard
    negatives, when ``spec.mining.method`` is set); ``mining`` is what the mining method depends on (its
    spec, operator and the records of its models), for the reuse record."""
    key = f"models.{name}" if key is None else key
    train, heldout = task.training_data(model_class(spec, key).data)
    torch.manual_seed(seed)            # the initial weights depend on the seed alone
    model, model_cfg = build_model(spec, task, key)
    model.prepare(train)
    if spec.mining.method is not None:
        if miner is None or not hasattr(train, "mine_with"):
            raise ConfigError(f"{join(key, 'mining.method')} is set, but {type(model).__name__} does not train on critic pairs "
                              f"(or no mining method could be built here)")
        train.mine_with(miner(model), spec.mining)
    batch_size = spec.trainer.batch_size

    def loss(gen):
        return model.loss(train.batch(gen, batch_size), gen)

    def evaluate():
        return {**model.score(heldout), **(train.logs() if hasattr(train, "logs") else {})}

    record = reuse_record(spec, task, seed, model_cfg, mining)
    meta = {"state_dim": model.space.dim if hasattr(model, "space") else None,
            **({"data": train.info} if getattr(train, "info", None) else {})}
    result = fit(model, loss, spec.trainer, Path(out_dir), seed=seed, name=name, record=record, model_config=model_cfg,
                 evaluate=evaluate, figures=lambda: task.training_figures(model), meta=meta,
                 extra_state=train.state(), dir_key=dir_key)
    model.eval()
    return model, result


def load_or_train(name: str, spec: ModelSpec, task, models_dir, *, seed: int, key: str | None = None,
                  miner: Optional[Callable] = None, mining: Optional[dict] = None,
                  dir_key: str = "models_dir"):
    """The model ``name``: from ``spec.checkpoint`` if given; else reused from ``models_dir/name`` when its record
    equals the current one (an unfinished run with the same record is resumed); else trained there."""
    key = f"models.{name}" if key is None else key
    cls = model_class(spec, key)
    if spec.checkpoint:
        model, payload = load_model(spec.checkpoint, cls, space=task.space.spec())
        return model, {"checkpoint": str(spec.checkpoint), "loaded": True, "record": payload["config"],
                       "steps": payload["meta"].get("step")}
    out_dir = Path(models_dir) / name
    ckpt = out_dir / "checkpoints" / "last.pt"
    if ckpt.exists():
        payload = read_checkpoint(ckpt)
        record = reuse_record(spec, task, seed, {**spec.model, **task.model_kwargs()}, mining)
        if not payload["meta"].get("final"):
            log.info("%s: resuming the unfinished run in %s (step %s)", name, out_dir, payload["meta"].get("step"))
            return train_model(name, replace(spec, trainer=replace(spec.trainer, resume=True)), task, out_dir,
                               seed=seed, key=key, miner=miner, mining=mining, dir_key=dir_key)
        changed = config_changes(payload["config"], record)
        if changed:
            raise CheckpointError(f"{ckpt} was trained under another record ({'; '.join(changed)[:400]}); delete "
                                  f"{out_dir} or point {dir_key} elsewhere")
        model, _ = load_model(ckpt, cls)
        metrics = out_dir / "train_metrics.json"
        try:
            done = json.loads(metrics.read_text()) if metrics.exists() else {}
        except ValueError as err:
            log.warning("%s: %s is unreadable (%s); the model is reused, its training record is left out",
                        name, metrics, err)
            done = {}
        return model, {**done, "reused": True, "record": record}
    model, result = train_model(name, spec, task, out_dir, seed=seed, key=key, miner=miner, mining=mining,
                                dir_key=dir_key)
    return model, {**result, "record": reuse_record(spec, task, seed, {**spec.model, **task.model_kwargs()}, mining)}
