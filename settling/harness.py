"""One harness for every experiment.

- ``run_methods(task, methods, contexts)``: each method is ``method(contexts, generator) ->
  MethodOutput``; every one is scored by the task's one validity rule and metrics.
- ``evaluate(cfg, out_dir)``: what ``eval/evaluate.py`` calls. It builds the experiment's typed config
  (``settling.config.build``: every value checked before anything runs), calls the experiment's
  ``run(cfg, out_dir) -> metrics``, and writes ``metrics.json`` with exactly the config that ran.
"""
from __future__ import annotations

import hashlib
import importlib
import os
import platform
import re
import sys
import time
from datetime import datetime
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Optional

import numpy as np
import torch

from settling.config import build, plain, to_dict
from settling.errors import ConfigError, Unsupported, require
from settling.io import DirectoryLock, write_json
from settling.logs import get_logger

log = get_logger(__name__)
DTYPES = {"float64": torch.float64, "float32": torch.float32}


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
    _target_: str = ""               # the experiment's run function (settling.experiments.<name>.run)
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


def experiment_module(cfg):
    """The module of the experiment ``cfg`` selects by its ``_target_`` (``settling.experiments.<name>.run``: only
    this package's experiments are run from a config); it has ``Config`` and ``run``."""
    target = plain(cfg).get("_target_") if hasattr(cfg, "get") else getattr(cfg, "_target_", None)
    if not target:
        raise ConfigError("no experiment selected: pass experiment=<name> (e.g. experiment=paper)")
    module = target[: -len(".run")] if target.endswith(".run") else None
    if module is None or not module.startswith("settling.experiments.") or module.count(".") != 2:
        raise ConfigError(f"_target_ must name an experiment of this package, settling.experiments.<name>.run; "
                          f"got {target!r}")
    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise ConfigError(f"_target_ {target!r} is not an importable experiment ({err})") from None


def typed(cfg):
    """The experiment's typed config: every value checked, nothing run."""
    return build(experiment_module(cfg).Config, cfg)


def _load() -> Optional[list]:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def _cpu_model() -> Optional[str]:
    try:
        with open("/proc/cpuinfo") as f:
            return next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), None)
    except OSError:
        return platform.processor() or None


def run_record(command: Optional[str], overrides) -> dict:
    """What a run was: the command line and its overrides, when, and on what (the load says how busy). The CPU,
    the kernels torch chose for it and numpy's version are there because trained models differ in float rounding
    from one machine to another: the same config and seed give the same bits on one machine."""
    return {"command": command or " ".join(["python", *sys.argv]), "overrides": list(overrides or []),
            "cpus": os.cpu_count(), "torch": torch.__version__, "numpy": np.__version__,
            "python": platform.python_version(), "cpu": _cpu_model(),
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "timing": {"date": datetime.now().isoformat(timespec="seconds"), "load_avg_start": _load()}}


def link_latest(out_dir: Path) -> None:
    """``<out_dir>/../latest`` -> ``out_dir``, for runs under a ``runs/`` folder (a missing link is no error)."""
    if "runs" not in out_dir.resolve().parts:
        return
    link = out_dir.parent / "latest"
    try:
        if link.is_symlink() or not link.exists():
            tmp = out_dir.parent / f".latest.{os.getpid()}"
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(out_dir.name)
            os.replace(tmp, link)
    except OSError:
        pass


def evaluate(cfg, out_dir: str | Path, *, command: Optional[str] = None, overrides=None, latest: bool = True) -> dict:
    """Run the configured experiment into ``out_dir``; returns its metrics. ``command`` and ``overrides``
    (default: this process's command line) open its ``table.md`` and are recorded in ``metrics.json``;
    ``latest`` points ``<out_dir>/../latest`` at it (off for the parts of a larger job). A second run into the same
    ``out_dir`` while this one runs is refused in one line (``DirectoryLock``)."""
    out_dir = Path(out_dir)
    with DirectoryLock(out_dir, f"another run (pid {{pid}}) is writing {out_dir}; wait for it to finish or choose "
                                f"another hydra.run.dir", ConfigError):
        return _evaluate(cfg, out_dir, command, overrides, latest)


def _evaluate(cfg, out_dir: Path, command, overrides, latest: bool) -> dict:
    module = experiment_module(cfg)
    spec = build(module.Config, cfg)
    out_dir.mkdir(parents=True, exist_ok=True)
    record = run_record(command, overrides)
    before = torch.get_num_threads()
    if spec.threads:
        torch.set_num_threads(int(spec.threads))
    try:
        t0 = time.perf_counter()
        metrics = module.run(spec, out_dir)
    finally:
        torch.set_num_threads(before)
    metrics.setdefault("timing", {})["total_s"] = time.perf_counter() - t0
    record["timing"]["load_avg_end"] = _load()
    metrics["run"] = record
    metrics["config"] = to_dict(spec)
    write_json(out_dir / "metrics.json", metrics)
    table = out_dir / "table.md"
    head = (f"# {spec.name}\n\nRun: `{record['command']}`" +
            (f"\n\nOverrides: `{' '.join(record['overrides'])}`" if record["overrides"] else "") +
            f"\n\n{record['timing']['date']}, load average {record['timing']['load_avg_start']} -> "
            f"{record['timing']['load_avg_end']}, {metrics['timing']['total_s']:.0f} s.\n\n")
    table.write_text(head + (table.read_text() if table.exists() else ""))
    if latest:
        link_latest(out_dir)
    log.info("%s: done in %.0f s; metrics.json, table.md and figures/ are in %s%s", spec.name,
             metrics["timing"]["total_s"], out_dir, f"; {metrics['headline']}" if metrics.get("headline") else "")
    return metrics
