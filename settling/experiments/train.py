"""Training one model on one task: the runner behind ``python train/train.py task=<task> model=<model>``.

Any model trains on any task that provides its data (``model.data``: demonstrations or critic pairs)
through the one trainer (``settling.learning.train.train_model``). The checkpoint lands in
``<run>/checkpoints/last.pt`` and carries the model's config, so ``models.<name>.checkpoint=<run>`` in
an evaluation loads it. A critic's hard negatives (``mining.method``) may settle with the task's own
analytic parts (``mean``, ``analytic``) and the critic itself.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.utils import get_class

from settling.components import Components
from settling.config import build
from settling.errors import ConfigError, require
from settling.experiments.evaluator import Experiment
from settling.harness import RunConfig
from settling.learning.loop import TrainerConfig
from settling.learning.train import ModelSpec, train_model
from settling.operator import OperatorConfig
from settling.tasks.base import MiningConfig


@dataclass
class TrainConfig(RunConfig):
    name: str = "train"
    _target_: str = "settling.experiments.train.Train"
    seed: int = 0                    # the initial weights and the batches
    task: Any = None                 # a task config (configs/task/), built as its class's Config
    model: Any = None                # a model config (configs/model/): _target_ and its sizes
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    mining: MiningConfig = field(default_factory=MiningConfig)     # a critic's hard negatives (method null: none)
    operator: OperatorConfig = field(default_factory=OperatorConfig)   # the mining method's operator

    def __post_init__(self):
        super().__post_init__()
        require(self.seed >= 0, "seed", ">= 0", self.seed)
        if not isinstance(self.task, dict) or "_target_" not in self.task:
            raise ConfigError(f"task must be a task config with a _target_ (configs/task/), got {self.task!r}")


def build_task(cfg: dict, *, dtype, device, progress: bool = True, key: str = "task"):
    """The task of a task config (its class's ``Config`` checks every value)."""
    try:
        cls = get_class(cfg["_target_"])
    except Exception as err:
        raise ConfigError(f"{key}._target_ {cfg['_target_']!r} cannot be imported: {err}") from None
    return cls(build(cls.Config, cfg, key), dtype=dtype, device=device, progress=progress)


class Train(Experiment):
    """One model trained on one task; its trainer writes its own TensorBoard events and checkpoint."""

    name = "train"
    Config = TrainConfig

    def run(self) -> dict:
        cfg = self.cfg
        task = build_task(cfg.task, dtype=cfg.torch_dtype, device=cfg.device)
        spec = ModelSpec(model=cfg.model, trainer=cfg.trainer, mining=cfg.mining)
        name = cfg.model["_target_"].rsplit(".", 1)[-1]
        comps = Components(task, cfg.operator, {name: spec}, {}, models_dir=self.out_dir, seed=cfg.seed,
                           models_key="", dir_key="hydra.run.dir")
        miner = comps.miner(name) if spec.mining.method is not None else None
        _, result = train_model(name, spec, task, self.out_dir, seed=cfg.seed, key="", miner=miner,
                                mining=comps.mining_record(name))
        return result
