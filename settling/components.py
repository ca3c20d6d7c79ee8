"""The learned components of an experiment, and the methods built on them.

An experiment names its models (``models: {name: ModelSpec}``) and its methods (``methods: {name: spec}``,
files of ``configs/method/``); a method names the components it is handed (a model, or the task's
``analytic`` energy or ``mean`` proposal). ``Components``:

- checks every method spec and every model spec before anything is trained (``check``);
- works out which models the chosen methods need, critics after the models their mining method uses;
- trains or reuses each one through the one ``load_or_train`` (optionally several at once, in worker
  processes), with its hard-negative miner built from its mining method on the current critic;
- builds the methods on the trained models (``methods``).
"""
from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional

import torch

from settling.config import join
from settling.errors import ConfigError, require
from settling.harness import ExperimentConfig
from settling.learning.checkpoints import check_checkpoint
from settling.learning.train import ModelSpec, build_model, load_or_train, model_class, reuse_record
from settling.learning.workers import TrainingPool
from settling.logs import get_logger
from settling.methods.multistart import DrawCache, MultiStartSettling
from settling.methods.build import REPORT_KEYS, build_method, check_draws, check_method, components_needed, plain
from settling.operator import operator_record

log = get_logger(__name__)


@dataclass
class TrainedRunConfig(ExperimentConfig):
    """What an experiment that trains models and runs methods on them shares (slalom, the Panda): the operator,
    the models and methods by name, which methods run, and how the models are trained or reused."""

    models: Dict[str, ModelSpec] = field(default_factory=dict)     # every learned model a method may name
    methods: Dict[str, Any] = field(default_factory=dict)          # method specs (configs/method/*.yaml)
    run: List[str] = field(default_factory=list)                   # the methods evaluated, in the report's order
    train_seed: int = 0              # the models' initial weights and batches
    models_dir: Optional[str] = None  # reuse models trained there under the same record (null: <run>/models)
    train_workers: int = 2           # models that need no other model train in this many processes at once
    progress: bool = True            # progress bars (planning, training)

    def __post_init__(self):
        super().__post_init__()
        require(len(self.run) > 0, "run", "a non-empty list of methods", list(self.run))
        require(self.train_seed >= 0, "train_seed", ">= 0", self.train_seed)
        require(self.train_workers >= 1, "train_workers", ">= 1", self.train_workers)
        require(self.models_dir is None or not Path(self.models_dir).expanduser().exists()
                or Path(self.models_dir).expanduser().is_dir(), "models_dir", "a directory (or a path to create)",
                self.models_dir)


class Components:
    """The task's analytic parts, the experiment's models (trained on demand) and its method specs."""

    def __init__(self, task, operator, models: Mapping[str, ModelSpec], methods: Mapping[str, dict], *,
                 models_dir, seed: int, models_key: str = "models", methods_key: str = "methods",
                 dir_key: str = "models_dir"):
        self.task, self.operator, self.specs, self.method_specs = task, operator, dict(models), dict(methods)
        self.models_dir, self.seed = Path(models_dir), int(seed)
        self.models_key, self.methods_key, self.dir_key = models_key, methods_key, dir_key
        self.fixed = task.fixed_components()
        self.trained: dict = {}
        self.training: dict = {}

    def key(self, name: str) -> str:
        """How the user's config spells model ``name`` (``models.<name>``; a lone model: the top level)."""
        return join(self.models_key, name) if self.models_key else ""

    def names(self) -> set:
        return {*self.fixed, *self.specs}

    def mining_spec(self, name: str):
        """The mining method's spec of model ``name`` (a name in ``methods`` or an inline spec), or None."""
        m = self.specs[name].mining.method
        if m is None:
            return None
        if isinstance(m, str):
            if m not in self.method_specs:
                raise ConfigError(f"{join(self.key(name), 'mining.method')} must name one of the methods "
                                  f"{sorted(self.method_specs)} or be a method spec, got {m!r}")
            return self.method_specs[m]
        return m

    def check(self, run, models=()) -> None:
        """ConfigError naming the first bad method or model spec among those ``run`` (and ``models``) need."""
        for name in run:
            if name not in self.method_specs:
                raise ConfigError(f"run lists {name!r}, which is not one of the methods {sorted(self.method_specs)}")
            check_method(self.method_specs[name], self.names(), self.operator, join(self.methods_key, name))
            other = plain(self.method_specs[name]).get("stream")
            if other is not None and other not in self.method_specs:
                raise ConfigError(f"{join(self.methods_key, name, 'stream')} must name one of the methods "
                                  f"{sorted(self.method_specs)} (it draws that method's stream), got {other!r}")
        for name in self.needed(run, models):
            with torch.random.fork_rng():            # building a model draws its initial weights
                build_model(self.specs[name], self.task, self.key(name))
            self.check_checkpoints(name)
            spec = self.mining_spec(name)
            if spec is not None:
                check_method(spec, self.names(), self.operator, join(self.key(name), "mining.method"))

    def check_checkpoints(self, name: str) -> None:
        """CheckpointError, before any work, for a checkpoint model ``name`` would load that ``load_model`` would
        refuse: ``models.<name>.checkpoint``, or a finished one under ``models_dir`` (nothing is built from it)."""
        spec = self.specs[name]
        if spec.checkpoint:
            check_checkpoint(spec.checkpoint, model_class(spec, self.key(name)), space=self.task.space.spec())
            return
        ckpt = self.models_dir / name / "checkpoints" / "last.pt"
        if ckpt.exists():
            check_checkpoint(ckpt, model_class(spec, self.key(name)))

    def needed(self, run, models=()) -> list[str]:
        """The models ``models`` and those the methods of ``run`` need, each after the models its own mining
        method uses."""
        order: list[str] = []

        def visit(name, chain=()):
            if name in order or name in self.fixed:
                return
            if name in chain:
                raise ConfigError(f"{self.key(name)}: its mining method needs itself through {list(chain)}")
            for dep in self.uses(name):
                visit(dep, (*chain, name))
            order.append(name)

        for name in models:
            if name not in self.specs:
                raise ConfigError(f"{self.models_key} has no model {name!r}; it has {sorted(self.specs)}")
            visit(name)
        for method in run:
            for c in components_needed(self.method_specs[method]):
                if c not in self.names():
                    raise ConfigError(f"{join(self.methods_key, method)} needs {c!r}, which is not one of the models "
                                      f"{sorted(self.specs)}")
                visit(c)
        return order

    # --- training -----------------------------------------------------------------------------------
    def record(self, name: str) -> dict:
        spec = self.specs[name]
        return reuse_record(spec, self.task, self.seed, {**spec.model, **self.task.model_kwargs()},
                            self.mining_record(name))

    def mining_record(self, name: str):
        spec = self.mining_spec(name)
        if spec is None:
            return None
        uses = [c for c in components_needed(spec) if c in self.specs and c != name]
        method = {k: v for k, v in plain(spec).items() if k not in REPORT_KEYS}   # a new label keeps the critic
        return {"spec": method, "operator": operator_record(self.operator), "uses": {c: self.record(c) for c in uses}}

    def miner(self, name: str):
        """critic -> mine(contexts, generator): settle training contexts on the current critic with the
        mining method, and say which settled states are bad (the task's rule)."""
        spec = self.mining_spec(name)
        key = join(self.key(name), "mining.method")

        def for_critic(critic):
            method = build_method(spec, {**self.fixed, **self.trained, name: critic}, self.task.space, self.operator, key)

            def mine(contexts, gen):
                critic.eval()
                states = method(contexts, gen).info["state"]
                critic.train()
                return states, self.task.mined_bad(states, contexts)
            return mine
        return for_critic

    def uses(self, name: str) -> list[str]:
        """The trained models that model ``name``'s mining method uses (they must exist before it trains)."""
        spec = self.mining_spec(name)
        return [c for c in ([] if spec is None else components_needed(spec)) if c != name and c in self.specs]

    def train(self, run, *, models=(), workers: int = 1) -> dict:
        """Train (or reuse) ``models`` and every model ``run`` needs; returns {name: model}. Models that need
        no other trained model are trained ``workers`` at a time in worker processes; a model that does (a
        critic that mines with a proposal) trains in this process as soon as those it uses are done, beside
        the workers' other models."""
        order = self.needed(run, models)
        todo = [n for n in order if self.mining_spec(n) is None and not self.specs[n].checkpoint
                and not (self.models_dir / n / "checkpoints" / "last.pt").exists()]
        # Longest first (training steps as the cost), so the longest model does not start last and wait on the
        # others; each model's result depends only on its own seed and key, never on this order.
        todo.sort(key=lambda n: -self.specs[n].trainer.steps)
        pooled = workers > 1 and len(todo) > 1
        with (TrainingPool(self, todo, workers) if pooled else nullcontext()) as pool:
            def finish(name):
                if name in self.trained:
                    return
                for dep in self.uses(name):
                    finish(dep)
                spec = self.specs[name]
                miner = self.miner(name) if self.mining_spec(name) is not None else None
                fresh = pool.result(name) if pool is not None and name in pool else None   # waits for its worker
                log.info("%s: training (or reusing) in %s", name, self.models_dir / name)
                model, result = load_or_train(name, spec, self.task, self.models_dir, seed=self.seed,
                                              key=self.key(name), miner=miner,
                                              mining=self.mining_record(name), dir_key=self.dir_key)
                result = fresh or result           # trained by a worker just now: its metrics, not "reused"
                for p in model.parameters():
                    p.requires_grad_(False)
                self.trained[name] = model
                self.training[name] = {k: result.get(k) for k in ("steps", "heldout", "reused", "checkpoint",
                                                                  "loaded", "record", "timing")}

            # what trains here first (it waits only for the models it uses), then the workers' models as they end
            for name in sorted(order, key=lambda n: pool is not None and n in pool):
                finish(name)
        self.training = {**{k: v for k, v in self.training.items() if k not in order},
                         **{n: self.training[n] for n in order}}
        return self.trained

    def methods(self, run) -> dict:
        """The methods of ``run`` on the trained models; the multi-start ones share one ``DrawCache``, so two that
        draw the same stream on the same contexts (a spec's ``stream``) sample their starts once."""
        comps = {**self.fixed, **self.trained}
        built = {name: build_method(self.method_specs[name], comps, self.task.space, self.operator,
                                    join(self.methods_key, name)) for name in run}
        check_draws(self.method_specs, built, self.methods_key)
        cache = DrawCache()
        for method in built.values():
            if isinstance(method, MultiStartSettling):
                method.draw_cache = cache
        return built
