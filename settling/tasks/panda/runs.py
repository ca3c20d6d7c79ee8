"""What an ``experiment=panda`` run saves and the Panda's analysis scripts read back: ``paths/<method>.pt`` and
``metrics.json``, read as data only and checked before any work."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import torch

from settling.errors import ConfigError
from settling.tasks.panda import problems as P


def read_paths(path, waypoints: Optional[int] = None) -> dict:
    """A run's ``paths/<method>.pt`` read as data only (``weights_only``) and checked on its own, before any work:
    {'problem': N ids, 'waypoints': (N, W, 7) float, 'valid': (N,) bool}, W = ``waypoints`` where given. Anything
    else is one ConfigError naming the file."""
    if not Path(path).is_file():
        raise ConfigError(f"no paths file at {path} (an experiment=panda run writes <run>/paths/<method>.pt)")
    where = f"{path} is not a run's paths file"
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:     # not a torch file, truncated, or a pickle of objects that are not data
        what = " ".join(str(err).split()).split(". ")[0][:100]
        raise ConfigError(f"{where} (unreadable as data: {type(err).__name__}{': ' + what if what else ''}); pass "
                          f"<run>/paths/<method>.pt of an experiment=panda run") from None
    if not isinstance(saved, dict) or not {"problem", "waypoints", "valid"} <= set(saved):
        got = sorted(map(str, saved)) if isinstance(saved, dict) else type(saved).__name__
        raise ConfigError(f"{where} (it holds {got}, not 'problem', 'waypoints' and 'valid'); pass <run>/paths/"
                          f"<method>.pt of an experiment=panda run")
    ids, w, valid = saved["problem"], saved["waypoints"], saved["valid"]
    n = len(ids) if isinstance(ids, (list, tuple)) and all(isinstance(i, str) for i in ids) else None
    want = f"({n}, {waypoints or 'W'}, {P.ARM})"
    if n is None:
        raise ConfigError(f"{where}: 'problem' must be a list of problem ids, got {type(ids).__name__}")
    if not (isinstance(w, torch.Tensor) and w.is_floating_point() and w.dim() == 3 and w.shape[0] == n
            and w.shape[2] == P.ARM and (waypoints is None or w.shape[1] == waypoints)):
        shape = tuple(w.shape) if isinstance(w, torch.Tensor) else type(w).__name__
        raise ConfigError(f"{path}: 'waypoints' has shape {shape}, expected {want} (its {n} problems, "
                          f"task.waypoints={waypoints or 'W'}, {P.ARM} joints): pass a paths file of this task's runs")
    if not (isinstance(valid, torch.Tensor) and valid.dtype == torch.bool and tuple(valid.shape) == (n,)):
        shape = (str(valid.dtype), tuple(valid.shape)) if isinstance(valid, torch.Tensor) else type(valid).__name__
        raise ConfigError(f"{path}: 'valid' must be ({n},) bool, one verdict per problem, got {shape}")
    return saved


def read_metrics(run_dir) -> dict:
    """A run's ``metrics.json``, checked to be an ``experiment=panda`` run's (one ConfigError naming the file)."""
    path = Path(run_dir) / "metrics.json"
    try:
        metrics = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ConfigError(f"cannot read {path} ({type(err).__name__}): pass an experiment=panda run's folder") from None
    if not isinstance(metrics, dict) or metrics.get("experiment") != "panda":
        got = metrics.get("experiment") if isinstance(metrics, dict) else type(metrics).__name__
        raise ConfigError(f"{path} is not an experiment=panda run's metrics (experiment={got})")
    return metrics
