"""The one evaluator: every experiment runs through ``Experiment.run``, in the same order.

An experiment is a config (``configs/experiment/<name>.yaml``) whose ``_target_`` names a subclass of
``Experiment`` in its task's folder (``settling.tasks.<task>.experiment``); the subclass supplies only what is its own:

    prepare()   its data and models                  -> metric blocks (training_set, training, ...)
    rows()      the result rows of its methods       -> metric blocks (per_k, overall, table, ...)
    phases()    the shared phases bound to its contexts (``settling.experiments.phases``), run as ``cfg.phases`` lists
    own()       what no other experiment measures    -> metric blocks (the paper's sweep, the denoising trace, ...)
    report(rep) its tables (and TensorBoard scalars); figures(rep) when ``figures.enabled``
    headline()  the run's one line; ``objective`` is what a Hydra sweep maximises

``metrics.json`` is written after the rows and again after the phases, so a long run's numbers outlive an error in
its report (or a kill: a provisional file has the config but no ``run`` record). ``evaluate(cfg, out_dir)``, what ``eval/evaluate.py`` and ``train/train.py`` call, builds the experiment's
typed config (``settling.config.build``: every value checked before anything runs), runs it and writes the final
``metrics.json`` with exactly the config that ran.
"""
from __future__ import annotations

import importlib
import os
import platform
import sys
import time
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch

from settling.components import Components
from settling.config import build, plain, to_dict
from settling.errors import ConfigError
from settling.experiments.phases import run_phases
from settling.harness import RunConfig
from settling.io import DirectoryLock, write_json
from settling.logs import get_logger
from settling.methods.build import label
from settling.reporting.reporter import Reporter

log = get_logger(__name__)


class Experiment:
    """One experiment on one task; subclasses set ``name`` and ``Config`` and override the stages they have."""

    name: str = ""
    Config = RunConfig

    def __init__(self, cfg, out_dir: Path):
        self.cfg, self.out_dir = cfg, Path(out_dir)
        self.timing: dict = {}
        self.metrics: dict = {"experiment": self.name, "timing": self.timing}

    @contextmanager
    def timed(self, key: str):
        """Time the block into ``timing[key]``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timing[key] = time.perf_counter() - t0

    # --- the stages an experiment may have (each a no-op here) ------------------------------------------------
    def prepare(self) -> dict:
        return {}

    def rows(self) -> dict:
        return {}

    def phases(self) -> dict[str, Callable[[], dict]]:
        return {}

    def own(self) -> dict:
        return {}

    def report(self, rep: Reporter) -> None:
        pass

    def figures(self, rep: Reporter) -> None:
        pass

    def headline(self) -> Optional[str]:
        return None

    def objective(self) -> Optional[float]:
        return None

    # --- the one order ------------------------------------------------------------------------------------------
    def run(self) -> dict:
        m = self.metrics
        m.update(self.prepare())
        m.update(self.rows())
        fns = self.phases()
        if fns:
            write_json(self.out_dir / "metrics.json", m)       # provisional: each stage's numbers as they come
            run_phases(m, self.timing, list(self.cfg.phases), fns)       # each phase timed as <phase>_s
        m.update(self.own())
        write_json(self.out_dir / "metrics.json", m)
        rep = Reporter(self.out_dir, self.cfg)
        self.report(rep)
        if self.cfg.figures.enabled:
            with self.timed("figures_s"):
                self.figures(rep)
        rep.close()
        if (objective := self.objective()) is not None:
            m["objective"] = objective
        if (headline := self.headline()) is not None:
            m["headline"] = headline
        return m


class TrainedExperiment(Experiment):
    """An experiment that trains models and runs the methods of ``cfg.run`` on them (``TrainedRunConfig``)."""

    def components(self, task, models=()) -> Components:
        """The task's parts, the config's models (trained or reused on demand) and its method specs, checked against
        ``cfg.run`` (and the ``models`` it may need besides) before anything trains."""
        cfg = self.cfg
        models_dir = Path(cfg.models_dir).expanduser() if cfg.models_dir else self.out_dir / "models"
        comps = Components(task, cfg.operator, cfg.models, cfg.methods, models_dir=models_dir, seed=cfg.train_seed)
        comps.check(cfg.run, models=models)
        return comps

    def train(self, comps: Components) -> dict:
        """Train what ``cfg.run`` needs (timed as ``training_s``); its methods, by name, and their labels."""
        with self.timed("training_s"):
            comps.train(self.cfg.run, workers=self.cfg.train_workers)
            methods = comps.methods(self.cfg.run)
        self.labels = {n: label(n, self.cfg.methods[n]) for n in self.cfg.run}
        return methods


def experiment_class(cfg):
    """The ``Experiment`` subclass that ``cfg``'s ``_target_`` names (only this package's experiments are run from a
    config: ``settling.experiments.evaluator.Experiment`` subclasses under ``settling.``); it has ``Config`` and ``run``."""
    target = plain(cfg).get("_target_") if hasattr(cfg, "get") else getattr(cfg, "_target_", None)
    if not target:
        raise ConfigError("no experiment selected: pass experiment=<name> (e.g. experiment=paper)")
    module, _, name = str(target).rpartition(".")
    if not module.startswith("settling."):
        raise ConfigError(f"_target_ must name an experiment class of this package (settling.tasks.<task>.experiment"
                          f".<Name>); got {target!r}")
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as err:
        raise ConfigError(f"_target_ {target!r} is not an importable experiment ({err})") from None
    if not (isinstance(cls, type) and issubclass(cls, Experiment)):
        raise ConfigError(f"_target_ {target!r} is not an experiment (a subclass of "
                          f"settling.experiments.evaluator.Experiment)")
    return cls


def typed(cfg):
    """The experiment's typed config: every value checked, nothing run."""
    return build(experiment_class(cfg).Config, cfg)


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
    cls = experiment_class(cfg)
    spec = build(cls.Config, cfg)
    out_dir.mkdir(parents=True, exist_ok=True)
    record = run_record(command, overrides)
    before = torch.get_num_threads()
    if spec.threads:
        torch.set_num_threads(int(spec.threads))
    try:
        t0 = time.perf_counter()
        experiment = cls(spec, out_dir)
        experiment.metrics["config"] = to_dict(spec)     # so the provisional metrics.json of a killed run says what ran
        metrics = experiment.run()
    finally:
        torch.set_num_threads(before)
    metrics.setdefault("timing", {})["total_s"] = time.perf_counter() - t0
    record["timing"]["load_avg_end"] = _load()
    metrics["run"] = record                              # its presence marks a finished run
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
