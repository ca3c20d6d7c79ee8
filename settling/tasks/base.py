"""A Task knows its contexts, its state space, its validity rule and metrics, its analytic parts, and
the data learning needs.

    contexts = task.contexts(seeds, ...)            # a BatchedContext, seed i -> default_rng(i)
    per_ctx  = task.score(output, contexts)         # {metric: (B,)}, always 'valid' and 'diverged'
    row      = task.summarise(per_ctx, contexts)    # the table row
    energy   = task.analytic_energy()               # E_constraint, or None where the task has none
    mean     = task.mean_proposal()                 # the analytic conditional mean, or None
    train, heldout = task.training_data(kind)       # 'demonstrations' or 'critic_pairs'
    bad      = task.mined_bad(states, contexts)     # (B,) which settled states a critic learns to avoid

A method never learns which task it runs on; the harness pairs the two and scores every method by
the task's one rule. A learned model is built with ``task.model_kwargs()`` (the state space's
spec and the feature layout), so no model knows a task's constants.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np
import torch

from settling.errors import ConfigError, require

TRAIN_SPAWN_KEY = 0x5E771E   # marks the training stream; evaluation streams never carry a spawn key


def training_rng(seed: int) -> np.random.Generator:
    """The training stream of data seed ``seed``: ``SeedSequence(seed, spawn_key=(TRAIN_SPAWN_KEY,))``. Every
    evaluation context and method stream is ``default_rng(i)`` for an integer ``i``, whose SeedSequence has
    an empty spawn key, so no evaluation stream can coincide with a training one."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(TRAIN_SPAWN_KEY,)))


@dataclass
class Batch:
    """What a model's ``loss`` takes: context features and states (demonstrations), or features and
    (positive, negative) state pairs of the same context (a critic), plus logs of how it was drawn."""

    features: torch.Tensor                        # (B, F) float32
    states: Optional[torch.Tensor] = None         # (B, D) demonstrations
    positives: Optional[torch.Tensor] = None      # (B, D) critic pairs
    negatives: Optional[torch.Tensor] = None      # (B, D)
    logs: dict = field(default_factory=dict)


@dataclass
class Demonstrations:
    """Valid states of a set of training contexts, flat over the demonstrations."""

    contexts: object                 # a BatchedContext of C contexts
    states: torch.Tensor             # (M, D)
    context: torch.Tensor            # (M,) int64 index into ``contexts``
    length: Optional[torch.Tensor] = None    # (M,) path length, where the task defines it
    code: Optional[torch.Tensor] = None      # (M,) mode / homotopy class, where the task defines it

    def __post_init__(self):
        self.features = self.contexts.features().float()          # (C, F) what every learned model reads

    def __len__(self) -> int:
        return self.states.shape[0]

    def batch(self, generator: torch.Generator, size: int) -> Batch:
        """``size`` demonstrations drawn uniformly with replacement."""
        i = torch.randint(0, len(self), (size,), generator=generator)
        return Batch(self.features[self.context[i]], self.states[i])

    def everything(self) -> Batch:
        return Batch(self.features[self.context], self.states)

    def state(self) -> Optional[dict]:
        return None                  # nothing to checkpoint


class Task:
    """Base class: subclasses set ``name`` and ``space`` and implement what they support."""

    name: str = "task"
    space = None

    def contexts(self, *args, **kw):
        raise NotImplementedError

    def score(self, output, contexts) -> dict:
        raise NotImplementedError

    def summarise(self, per_context: dict, contexts) -> dict:
        raise NotImplementedError

    def sweep_point(self, per_context: dict) -> dict:
        """A sweep's numbers at one point (``settling.experiments.phases``): ``success``, the share of valid
        outputs (the one name every task's rows use for it), plus what the task adds."""
        return {"success": float(per_context["valid"].double().mean())}

    def analytic_energy(self):
        return None

    def analytic_terms(self) -> dict:
        """The analytic energy's parts the learned one is compared with, term by term: {'constraint', 'quality',
        'total'} where it has them (the alignment phase)."""
        raise ConfigError(f"the {self.name} task has no analytic energy to align a learned one with")

    def alignment_regions(self, states, contexts) -> dict:
        """{region: (M,) bool} of settled ``states``, where the alignment phase compares gradients; one of them
        is 'active' (within the analytic energy's reach)."""
        raise ConfigError(f"the {self.name} task defines no regions for the alignment")

    def mean_proposal(self):
        return None

    def fixed_components(self) -> dict:
        """{name: component} a method spec may name without a trained model: ``analytic`` (the analytic energy)
        and ``mean`` (the analytic conditional mean), where the task has them; a task may add its own."""
        return {k: v for k, v in (("analytic", self.analytic_energy()), ("mean", self.mean_proposal())) if v is not None}

    # --- what learning needs -----------------------------------------------------------------------
    def model_kwargs(self) -> dict:
        """The keyword arguments every learned model of this task is built with: ``space`` (the state
        space's spec) and ``features`` (how ``context.features()`` is laid out)."""
        raise ConfigError(f"the {self.name} task has no learned models")

    def training_data(self, kind: str):
        """(train, heldout) of ``kind``: 'demonstrations' (``Demonstrations``) or 'critic_pairs'
        (``settling.learning.pairs.CriticPairs``)."""
        raise ConfigError(f"the {self.name} task provides no {kind} for learning")

    def mined_bad(self, states: torch.Tensor, contexts) -> torch.Tensor:
        """(B,) bool: the settled ``states`` in ``contexts`` that a critic should learn to avoid."""
        raise ConfigError(f"the {self.name} task has no rule for mined states")

    def record(self, kind: str) -> dict:
        """What of the task a model trained on its ``kind`` data depends on (part of its reuse key)."""
        return {}

    def training_figures(self, model) -> dict:
        """{name: Figure} drawn during training (TensorBoard): what the model makes of a few contexts."""
        return {}


@dataclass
class MiningConfig:
    """Hard negatives for a critic (IBC-style): every ``every`` steps the ``method`` (a method spec, or the
    name of one of the experiment's methods) settles ``contexts`` training contexts on the current critic,
    and each settled state the task calls bad (``Task.mined_bad``) replaces a negative of its context."""

    method: Any = None               # null: no mining
    every: int = 250                 # training steps between two mining rounds
    contexts: int = 256              # training contexts settled per round
    fraction: float = 0.5            # share of each batch's negatives drawn from the mined pool, once it exists
    slot: str = "first"              # which negative a mined state replaces: 'first' (slot 0) or 'random'

    def __post_init__(self):
        require(self.every >= 1, "every", ">= 1", self.every)
        require(self.contexts >= 1, "contexts", ">= 1", self.contexts)
        require(0 <= self.fraction <= 1, "fraction", "in [0, 1]", self.fraction)
        require(self.slot in ("first", "random"), "slot", "'first' or 'random'", self.slot)


class CriticPairs:
    """Same-context (positive, negative) states for a margin critic, and the pool of mined negatives.

    ``batch`` draws contexts, a positive and a negative of each; once ``mine_with`` has attached a miner
    (``mine(contexts, generator) -> (states (n, D), bad (n,))``), every ``mining.every`` draws it settles
    ``mining.contexts`` contexts and each bad result replaces a negative of its context: the operator's
    own failure modes become negatives. The pool lives in ``state()``, which the training loop
    checkpoints, so a resumed run is bit-identical.
    """

    def __init__(self, features, positives, negatives, contexts, info: Optional[dict] = None):
        self.features = features.float()                    # (C, F)
        self.positives = positives.float()                  # (C, P, D)
        self.negatives = negatives.float()                  # (C, Q, D)
        self.contexts = contexts                            # a BatchedContext of the C contexts (for mining)
        self.info = info or {}
        self.mine, self.mining = None, None
        self.hard = {"states": None, "step": 0, "mined": 0}

    def __len__(self) -> int:
        return self.positives.shape[0]

    def mine_with(self, mine: Callable, mining: MiningConfig) -> None:
        self.mine, self.mining = mine, mining

    def _mine(self, gen) -> int:
        C, Q = self.negatives.shape[:2]
        idx = torch.randperm(C, generator=gen)[: self.mining.contexts]
        states, bad = self.mine(self.contexts[idx], gen)
        pool = self.hard["states"] if self.hard["states"] is not None else self.negatives.clone()
        if self.mining.slot == "first":
            pool[idx[bad], 0] = states[bad].float()
        else:
            s = torch.randint(0, Q, (len(idx),), generator=gen)
            pool[idx[bad], s[bad]] = states[bad].float()
        self.hard["states"] = pool
        self.hard["mined"] = int(bad.sum())
        return self.hard["mined"]

    def batch(self, gen: torch.Generator, size: int) -> Batch:
        hard = self.hard
        hard["step"] += 1
        C, P = self.positives.shape[:2]
        Q = self.negatives.shape[1]
        c = torch.randint(0, C, (size,), generator=gen)
        sp = self.positives[c, torch.randint(0, P, (size,), generator=gen)]
        q = torch.randint(0, Q, (size,), generator=gen)
        sn = self.negatives[c, q]
        logs = {}
        if self.mine is not None:
            if hard["step"] % self.mining.every == 0:
                logs["mined_bad"] = self._mine(gen)
            if hard["states"] is not None:
                use = torch.rand(size, generator=gen) < self.mining.fraction
                sn = torch.where(use[:, None], hard["states"][c, 0 if self.mining.slot == "first" else q], sn)
        return Batch(self.features[c], positives=sp, negatives=sn, logs=logs)

    def state(self) -> dict:
        return self.hard

    def logs(self) -> dict:
        return {} if self.mine is None else {"last_mined_bad": self.hard["mined"]}
