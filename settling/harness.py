"""One harness for every method.

- ``run_methods(task, methods, contexts)``: each method is ``method(contexts, generator) ->
  MethodOutput``; every one is scored by the task's one validity rule and metrics.
- ``RunConfig``: what every run's config shares; ``ExperimentConfig`` adds the operator and the figures. The experiments themselves run through the one evaluator,
  ``settling.experiments.evaluator``.
"""
from __future__ import annotations

import hashlib
import re
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Optional

import torch

from settling.errors import ConfigError, Unsupported, require
from settling.logs import get_logger
from settling.operator import OperatorConfig
from settling.reporting.reporter import FiguresConfig

log = get_logger(__name__)
DTYPES = {"float64": torch.float64, "float32": torch.float32}


def run_methods(task, methods: Mapping[str, Callable], contexts, *,
                generator: Optional[Callable[[str], torch.Generator]] = None) -> tuple[dict, dict]:
    """Run each method on the same contexts and score it by the task's rule.

    ``generator(name)``, if given, makes each method's seeded ``torch.Generator`` (``name``: its ``stream``). Returns
    ({name: table row}, {name: detail}), the detail holding the method's output, the per-context
    metrics and the seconds taken. A method that cannot represent these contexts (it raises
    ``Unsupported``: a flat model asked about more obstacles than it has slots for) gets the row
    ``{"n/a": reason}`` and no detail.
    """
    rows, raw = {}, {}
    for name, method in methods.items():
        t0 = time.perf_counter()
        try:
            out = method(contexts, None if generator is None else generator(stream(name, method)))
        except Unsupported as err:
            rows[name] = {"n/a": str(err)}
            continue
        seconds = time.perf_counter() - t0
        per_context = task.score(out, contexts)
        rows[name] = {**task.summarise(per_context, contexts), **cost(out, seconds, len(contexts))}
        raw[name] = {"output": out, "waypoints": out.paths, "info": out.info, **per_context, "seconds": seconds}
    return rows, raw


def stream(name: str, method) -> str:
    """The name whose stream method ``name`` draws from: its spec's ``stream`` (another method's name: the same
    draws, so two methods can be compared on the same starts), or its own name."""
    return getattr(method, "stream", None) or name


def method_generator(name: str, *, k: int = 0, draw: int = 0) -> torch.Generator:
    """The seeded generator of method ``name`` for draw ``draw`` at K = ``k``: every stochastic choice
    of (method, K, draw) has its own stream, a function of the method's name alone (sha256 of
    ``name/k/draw``), so adding or removing a method changes no other method's numbers."""
    digest = hashlib.sha256(f"{name}/{k}/{draw}".encode()).digest()
    return torch.Generator().manual_seed(int.from_bytes(digest[:8], "little") & (2 ** 63 - 1))


def cost(out, seconds: float, n: int) -> dict:
    """What a method's run cost, per context: network and gradient evaluations (deterministic), and
    wall time under ``timing`` (the one key that differs between two runs of the same config). A run with
    the operator's stopping rule adds the steps its paths used (p50, max) and what stopped them (the
    tolerance, a stalled line search, or the cap)."""
    row = {"net_evals_per_context": out.net_evals, "grad_evals_per_context": out.grad_evals,
           "timing": {"wall_s": seconds, "wall_ms_per_context": 1e3 * seconds / n}}
    stats = out.info.get("stats") if isinstance(out.info, dict) else None
    if getattr(stats, "steps_used", None) is not None:
        used = stats.steps_used.double()
        row["steps_used"] = {"p50": float(used.median()), "max": int(used.max())}
        stall = stats.stalled if stats.stalled is not None else torch.zeros_like(stats.stopped)
        row["stopped_by"] = {"tolerance": float((stats.stopped & ~stall).double().mean()),
                             "stall": float((stats.stopped & stall).double().mean()),
                             "cap": float((~stats.stopped & ~stats.diverged).double().mean())}
    return row


def score(task, method, contexts, generator=None) -> dict:
    """One method's table row on ``contexts``."""
    out = method(contexts, generator)
    return task.summarise(task.score(out, contexts), contexts)


@dataclass
class RunConfig:
    """What every evaluation shares: which experiment, where it runs, and how it logs."""

    name: str = "run"                # the run's name (its directory runs/<name>/<time>)
    _target_: str = ""               # the experiment's class (settling.tasks.<task>.experiment.<Name>)
    device: str = "cpu"              # 'cpu', 'cuda' or 'cuda:N'
    dtype: str = "float64"           # 'float64' or 'float32': the dtype of contexts and settled states
    threads: Optional[int] = None    # torch threads for the evaluation (null: torch's default)
    tensorboard: bool = True         # TensorBoard events in <run>/tb

    def __post_init__(self):
        require(self.dtype in DTYPES, "dtype", f"one of {sorted(DTYPES)}", self.dtype)
        require(self.device == "cpu" or re.fullmatch(r"cuda(:\d+)?", self.device) is not None, "device",
                "'cpu', 'cuda' or 'cuda:N'", self.device)
        if self.device.startswith("cuda") and not torch.cuda.is_available():
            raise ConfigError(f"device={self.device} but no CUDA device is available")
        require(self.threads is None or self.threads >= 1, "threads", "null (torch's default) or >= 1", self.threads)

    @property
    def torch_dtype(self) -> torch.dtype:
        return DTYPES[self.dtype]


@dataclass
class ExperimentConfig(RunConfig):
    """What every experiment's config shares beyond the run: the settling operator and the figures."""

    operator: OperatorConfig = field(default_factory=OperatorConfig)
    figures: FiguresConfig = field(default_factory=FiguresConfig)
