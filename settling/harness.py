"""One harness for every experiment.

- ``run_methods(task, methods, contexts)``: each method is ``method(contexts, generator) ->
  MethodOutput``; every one is scored by the task's one validity rule and metrics.
- ``evaluate(cfg)``: what ``eval/evaluate.py`` calls. It checks the config, calls the experiment's
  runner ``runner(cfg, out_dir) -> metrics``, and writes ``metrics.json`` into the run directory.
"""
from __future__ import annotations

import hashlib
import math
import re
import sys
import time
from pathlib import Path
from typing import Callable, Mapping, Optional

import torch
from hydra.utils import instantiate
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from omegaconf import DictConfig, OmegaConf

from settling.errors import ConfigError, Unsupported, require
from settling.io import write_json
from settling.logs import get_logger
from settling.methods.settling import validate_operator_config
from settling.resources import require_memory
from settling.tasks.geometric import GeometricContext, GeometricTask, make_contexts

log = get_logger(__name__)


def run_methods(task, methods: Mapping[str, Callable], contexts, *,
                generator: Optional[Callable[[str], torch.Generator]] = None) -> tuple[dict, dict]:
    """Run each method on the same contexts and score it by the task's rule.

    ``generator(name)``, if given, makes each method's seeded ``torch.Generator``. Returns
    ({name: table row}, {name: detail}), the detail holding the method's output, the per-context
    metrics and the seconds taken. A method that cannot represent these contexts (it raises
    ``Unsupported``: a flat model asked about more obstacles than it has slots for) gets the row
    ``{"n/a": reason}`` and no detail.
    """
    rows, raw = {}, {}
    for name, method in methods.items():
        t0 = time.perf_counter()
        try:
            out = method(contexts, None if generator is None else generator(name))
        except Unsupported as err:
            rows[name] = {"n/a": str(err)}
            continue
        seconds = time.perf_counter() - t0
        per_context = task.score(out, contexts)
        rows[name] = {**task.summarise(per_context, contexts), **cost(out, seconds, len(contexts))}
        raw[name] = {"output": out, "waypoints": out.paths, "info": out.info, **per_context, "seconds": seconds}
    return rows, raw


def method_generator(name: str, *, k: int = 0, draw: int = 0) -> torch.Generator:
    """The seeded generator of method ``name`` for draw ``draw`` at K = ``k``: every stochastic choice
    of (method, K, draw) has its own stream, a function of the method's name alone (sha256 of
    ``name/k/draw``), so adding or removing a method changes no other method's numbers."""
    digest = hashlib.sha256(f"{name}/{k}/{draw}".encode()).digest()
    return torch.Generator().manual_seed(int.from_bytes(digest[:8], "little") & (2 ** 63 - 1))


def cost(out, seconds: float, n: int) -> dict:
    """What a method's run cost, per context: network and gradient evaluations (deterministic), and
    wall time under ``timing`` (the one key that differs between two runs of the same config)."""
    return {"net_evals_per_context": out.net_evals, "grad_evals_per_context": out.grad_evals,
            "timing": {"wall_s": seconds, "wall_ms_per_context": 1e3 * seconds / n}}


def score(task, method, contexts, generator=None) -> dict:
    """One method's table row on ``contexts``."""
    out = method(contexts, generator)
    return task.summarise(task.score(out, contexts), contexts)


def contexts_from_cfg(cfg, *, jitter=None, n=None) -> GeometricContext:
    n = cfg.contexts.n if n is None else n
    seeds = range(cfg.contexts.first_seed, cfg.contexts.first_seed + n)
    return make_contexts(seeds, cfg.contexts.jitter if jitter is None else jitter,
                         dtype=torch_dtype(cfg.dtype), device=cfg.device)


def task_from_cfg(cfg, state: Optional[str] = None) -> GeometricTask:
    """The paper's task on the config's state space, dtype and device."""
    return GeometricTask(cfg.operator.state if state is None else state, dtype=torch_dtype(cfg.dtype), device=cfg.device)


def torch_dtype(name: str) -> torch.dtype:
    try:
        return {"float64": torch.float64, "float32": torch.float32}[name]
    except KeyError:
        raise ConfigError(f"dtype must be 'float64' or 'float32', got {name!r}") from None


MAX_SEED = 2 ** 63 - 1
STREAM_OFFSET_MAX = 30000       # the largest method-stream offset (the tie-break, i + 30000)
# Per context, the paper experiment keeps its methods' paths and the denoising baseline's noise stream
# (steps x N x 2 float64, 64 KB at the defaults), which dominates.
BYTES_PER_CONTEXT = 100 * 40 * 2 * 8 + 6 * (120 + 1) * 16 + 6 * 40 * 2 * 8


def check_common(cfg) -> None:
    """Value checks shared by experiments; each names the offending key."""
    c = cfg.contexts
    require(c.n >= 1, "contexts.n", ">= 1 (the context set is empty otherwise)", c.n)
    require(c.first_seed >= 0, "contexts.first_seed", ">= 0", c.first_seed)
    require(c.first_seed + c.n - 1 + STREAM_OFFSET_MAX <= MAX_SEED, "contexts.first_seed",
            f"at most {MAX_SEED - STREAM_OFFSET_MAX - c.n + 1} (its method streams i + 30000 must fit in int64)",
            c.first_seed)
    require(math.isfinite(c.jitter) and 0 <= c.jitter <= 1, "contexts.jitter",
            "in [0, 1] (beyond 1 the obstacles leave the band |y| <= 1 the paths live in)", c.jitter)
    if c.jitter > 0.25:
        log.warning("contexts.jitter=%g is outside what the paper's operator was validated on (0 .. 0.20)", c.jitter)
    require_memory("contexts.n", c.n, c.n * BYTES_PER_CONTEXT)
    require(cfg.device == "cpu" or re.fullmatch(r"cuda(:\d+)?", cfg.device) is not None, "device",
            "'cpu', 'cuda' or 'cuda:N'", cfg.device)
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device={cfg.device} but no CUDA device is available")
    require(cfg.threads is None or cfg.threads >= 1, "threads", "null (torch's default) or >= 1", cfg.threads)
    if "figures" in cfg:   # checked before anything runs: a bad format used to fail only when the first figure was saved
        supported = sorted(FigureCanvasAgg(Figure()).get_supported_filetypes())
        bad = [f for f in cfg.figures.formats if f not in supported]
        require(not bad, "figures.formats", f"a list of {supported}", list(cfg.figures.formats))
    torch_dtype(cfg.dtype)
    validate_operator_config(cfg.operator)
    if cfg.runner is None:
        raise ConfigError("no experiment selected: pass experiment=<name> (e.g. experiment=paper)")


COMMON_BLOCKS = ("name", "runner", "device", "dtype", "threads", "tensorboard")


def recorded_config(cfg: DictConfig, runner) -> dict:
    """The resolved config of what ran: the common keys and the blocks the experiment's module
    declares in ``CONFIG_BLOCKS`` (all of it when the module declares none)."""
    full = OmegaConf.to_container(cfg, resolve=True)
    func = getattr(runner, "func", runner)
    blocks = getattr(sys.modules.get(func.__module__), "CONFIG_BLOCKS", None)
    if blocks is None:
        return full
    return {k: full[k] for k in (*COMMON_BLOCKS, *blocks) if k in full}


def evaluate(cfg: DictConfig, out_dir: str | Path) -> dict:
    """Run the configured experiment into ``out_dir``; returns its metrics."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    check_common(cfg)
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    runner = instantiate(cfg.runner)
    t0 = time.perf_counter()
    metrics = runner(cfg, out_dir)
    metrics.setdefault("timing", {})["total_s"] = time.perf_counter() - t0
    metrics["config"] = recorded_config(cfg, runner)
    write_json(out_dir / "metrics.json", metrics)
    log.info("%s: done in %.0f s; metrics.json, table.md and figures/ are in %s%s", cfg.name,
             metrics["timing"]["total_s"], out_dir,
             f"; {metrics['headline']}" if metrics.get("headline") else "")
    return metrics
