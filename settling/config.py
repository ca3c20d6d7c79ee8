"""Typed schemas for the Hydra configs, so that a typo is an error and not a silent default.

``register_configs()`` stores ``EvalSchema`` as ``eval_schema``; ``configs/eval.yaml`` lists it
first in its defaults, so every key of every experiment file is checked against it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, List, Optional

from hydra.core.config_store import ConfigStore

from settling.methods import OperatorConfig

# The repository's configs/ (the package is installed editable from the repository).
CONFIG_DIR = str(Path(__file__).resolve().parents[1] / "configs")


@dataclass
class ContextsConfig:
    first_seed: int = 0      # context seed i means numpy.random.default_rng(i)
    n: int = 100
    jitter: float = 0.08


@dataclass
class SweepConfig:
    enabled: bool = True
    jitters: List[float] = field(default_factory=lambda: [0.0, 0.04, 0.08, 0.12, 0.16, 0.20])
    sigmas: List[float] = field(default_factory=lambda: [0.05, 0.10, 0.20, 0.30, 0.40, 0.50])
    jitter_sigma: float = 0.30   # sigma held fixed during the jitter sweep
    sigma_jitter: float = 0.08   # jitter held fixed during the sigma sweep


@dataclass
class FiguresConfig:
    enabled: bool = True
    formats: List[str] = field(default_factory=lambda: ["png", "pdf"])
    animation: bool = True
    # Dynamics snapshots and animation (evidence-I.md, "Figures of the released package").
    dynamics_lr: float = 0.006
    dynamics_sigma: float = 0.025
    dynamics_seed: int = 42
    dynamics_steps: int = 120
    snapshots: List[int] = field(default_factory=lambda: [0, 10, 30, 60, 120])
    # Ambiguity sweep.
    ambiguity_n: int = 30
    ambiguity_max: float = 0.5
    ambiguity_steps: int = 100
    ambiguity_seed: int = 17
    commitment_seeds: int = 100
    commit_threshold: float = 0.15


@dataclass
class BenchConfig:
    batch_sizes: List[int] = field(default_factory=lambda: [100, 1000, 10000, 100000])
    steps: int = 120
    repeats: int = 3
    loop_contexts: int = 100     # contexts the Python-loop reference runs (it is slow)


@dataclass
class EvalSchema:
    runner: Any = None           # {_target_: settling.experiments.<name>.run, _partial_: true}
    name: str = "paper"
    device: str = "cpu"
    dtype: str = "float64"
    threads: Optional[int] = None
    tensorboard: bool = True
    contexts: ContextsConfig = field(default_factory=ContextsConfig)
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    sweep: SweepConfig = field(default_factory=SweepConfig)
    ablations: bool = True
    figures: FiguresConfig = field(default_factory=FiguresConfig)
    bench: BenchConfig = field(default_factory=BenchConfig)


def register_configs() -> None:
    ConfigStore.instance().store(name="eval_schema", node=EvalSchema)
