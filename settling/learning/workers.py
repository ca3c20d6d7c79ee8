"""Training independent models in worker processes, so that two cores train two models at once.

Each worker trains one model through the same ``load_or_train`` as the main process, at one torch
thread (as the serial path does), so the weights do not depend on the number of workers. Workers
die with their parent: on Linux each asks the kernel for SIGKILL when its parent exits
(``PR_SET_PDEATHSIG``), so a ``kill -9`` of the main process leaves no orphan training on. A worker
that dies is one line naming the model; what the other workers trained is kept (their
checkpoints are written as they go, and an unfinished one resumes on the next run).
"""
from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict

import torch
from hydra.utils import get_class

from settling.config import build
from settling.errors import TrainingError
from settling.learning.train import ModelSpec, load_or_train
from settling.logs import get_logger

log = get_logger(__name__)
PR_SET_PDEATHSIG = 1


def _die_with_parent(parent: int) -> None:
    """Worker initialiser: SIGKILL this process when its parent dies (Linux), and at once if it already has."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):      # not Linux: the parent's pool shutdown is all there is
        pass
    if os.getppid() != parent:
        os._exit(1)
    os.environ["SETTLING_PROGRESS"] = "off"


def _train_one(name: str, task_target: str, task_cfg: dict, spec: dict, models_dir: str, seed: int, key: str,
               dir_key: str) -> dict:
    """One model, in a worker process: the task rebuilt from its config, one torch thread, no progress bar."""
    torch.set_num_threads(1)
    cls = get_class(task_target)
    task = cls(build(cls.Config, task_cfg), progress=False)
    _, result = load_or_train(name, build(ModelSpec, spec), task, models_dir, seed=seed, key=key, dir_key=dir_key)
    return result


def train_in_workers(components, names: list, workers: int) -> dict:
    """Train the models ``names`` of ``components`` in ``workers`` processes at once; returns {name: result}."""
    task = components.task
    target = f"{type(task).__module__}.{type(task).__name__}"
    log.info("training %s in %d worker processes", ", ".join(names), min(workers, len(names)))
    done = {}
    with ProcessPoolExecutor(max_workers=min(workers, len(names)), mp_context=mp.get_context("spawn"),
                             initializer=_die_with_parent, initargs=(os.getpid(),)) as pool:
        futures = {pool.submit(_train_one, n, target, asdict(task.cfg), asdict(components.specs[n]),
                               str(components.models_dir), components.seed, components.key(n),
                               components.dir_key): n for n in names}
        try:
            for future in as_completed(futures):
                done[futures[future]] = future.result()
        except BrokenProcessPool:
            left = sorted(set(names) - set(done))
            raise TrainingError(f"a training worker died (killed, or out of memory) while training {', '.join(left)}; "
                                f"what was trained is kept in {components.models_dir} and an unfinished run resumes "
                                f"when you run the same command again") from None
    return done
