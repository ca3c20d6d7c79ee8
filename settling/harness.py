"""One harness for every experiment.

- ``run_methods(methods, context)``: each method is ``method(context) -> (waypoints, info)``; every
  one is scored by the same validity rule and metrics (``settling.envs.geometric``).
- ``evaluate(cfg)``: what ``eval/evaluate.py`` calls. It checks the config, calls the experiment's
  runner ``runner(cfg, out_dir) -> metrics``, and writes ``metrics.json`` into the run directory.
"""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Callable, Mapping

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from settling.errors import ConfigError, require  # noqa: F401  (re-exported for the runners)
from settling.envs.geometric import GeometricContext, make_contexts, path_metrics, summarize


def run_methods(methods: Mapping[str, Callable], context: GeometricContext) -> tuple[dict, dict]:
    """Run each method on the same contexts. Returns ({name: table row}, {name: per-context detail}),
    the detail holding the paths, the method's info, the per-context metrics and the seconds taken."""
    rows, raw = {}, {}
    for name, method in methods.items():
        t0 = time.perf_counter()
        waypoints, info = method(context)
        per_context = path_metrics(waypoints, context, info.get("diverged"))
        rows[name] = summarize(per_context, context.seeds)
        raw[name] = {"waypoints": waypoints, "info": info, **per_context, "seconds": time.perf_counter() - t0}
    return rows, raw


def contexts_from_cfg(cfg, *, jitter=None, n=None) -> GeometricContext:
    n = cfg.contexts.n if n is None else n
    seeds = range(cfg.contexts.first_seed, cfg.contexts.first_seed + n)
    return make_contexts(seeds, cfg.contexts.jitter if jitter is None else jitter,
                         dtype=torch_dtype(cfg.dtype), device=cfg.device)


def torch_dtype(name: str) -> torch.dtype:
    try:
        return {"float64": torch.float64, "float32": torch.float32}[name]
    except KeyError:
        raise ConfigError(f"dtype must be 'float64' or 'float32', got {name!r}") from None


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials (95% by default)."""
    if n <= 0:
        raise ValueError("Wilson interval needs n > 0")
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # Exact ends at k = 0 and k = n (the formula gives them up to rounding).
    return (0.0 if k == 0 else max(0.0, centre - half)), (1.0 if k == n else min(1.0, centre + half))


def check_common(cfg) -> None:
    """Value checks shared by experiments; each names the offending key."""
    if cfg.contexts.n <= 0:
        raise ConfigError(f"contexts.n must be > 0 (the context set is empty), got {cfg.contexts.n}")
    if cfg.contexts.first_seed < 0:
        raise ConfigError(f"contexts.first_seed must be >= 0, got {cfg.contexts.first_seed}")
    if cfg.contexts.jitter < 0:
        raise ConfigError(f"contexts.jitter must be >= 0, got {cfg.contexts.jitter}")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device={cfg.device} but no CUDA device is available")
    torch_dtype(cfg.dtype)
    from settling.methods import validate_operator_config
    try:
        validate_operator_config(cfg.operator)
    except ValueError as err:
        msg = str(err)
        raise ConfigError(msg if msg.startswith("operator.") else f"operator.{msg}") from None
    if cfg.runner is None:
        raise ConfigError("no experiment selected: pass experiment=<name> (e.g. experiment=paper)")


def write_json(path: Path, obj) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")
    os.replace(tmp, path)


def _json_default(o):
    if isinstance(o, torch.Tensor):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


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
    metrics["config"] = OmegaConf.to_container(cfg, resolve=True)
    write_json(out_dir / "metrics.json", metrics)
    return metrics
