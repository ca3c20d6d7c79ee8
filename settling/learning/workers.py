"""Training independent models in worker processes, so that two cores train two models at once.

Each worker trains one model through the same ``load_or_train`` as the main process, at one torch
thread (as the serial path does), so the weights do not depend on the number of workers. Workers
die with their parent (``settling.processes.die_with_parent``: on Linux the kernel's SIGKILL when the parent
exits, ``PR_SET_PDEATHSIG``; elsewhere a thread that polls the parent's pid), so a ``kill -9`` of the main
process leaves no orphan training on. A worker
that dies is one line naming the model; what the other workers trained is kept (their
checkpoints are written as they go, and an unfinished one resumes on the next run).
"""
from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict

import torch
from hydra.utils import get_class

from settling.config import build
from settling.errors import TrainingError
from settling.learning.train import ModelSpec, load_or_train
from settling.logs import get_logger
from settling.processes import die_with_parent

log = get_logger(__name__)


def _die_with_parent(parent: int) -> None:
    """Worker initialiser: end this process when its parent dies, and at once if it already has; no progress bars."""
    die_with_parent(parent)
    os.environ["SETTLING_PROGRESS"] = "off"


def worker_pool(workers: int) -> ProcessPoolExecutor:
    """``workers`` spawned processes that die with this one (start it from the main thread: see
    ``settling.processes``)."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                               initializer=_die_with_parent, initargs=(os.getpid(),))


def _train_one(name: str, task_target: str, task_cfg: dict, spec: dict, models_dir: str, seed: int, key: str,
               dir_key: str) -> dict:
    """One model, in a worker process: the task rebuilt from its config, one torch thread, no progress bar."""
    torch.set_num_threads(1)
    cls = get_class(task_target)
    task = cls(build(cls.Config, task_cfg), progress=False)
    _, result = load_or_train(name, build(ModelSpec, spec), task, models_dir, seed=seed, key=key, dir_key=dir_key)
    return result


class TrainingPool:
    """The models ``names`` of ``components`` training in ``workers`` processes at once, all submitted on entry;
    ``result(name)`` waits for one of them, so the caller can go on with what needs only the models done so
    far (a critic that mines with one of them trains in the main process beside the rest)."""

    def __init__(self, components, names: list, workers: int):
        self.components, self.names, self.workers = components, list(names), min(workers, len(names))
        self.futures, self.done = {}, {}

    def __enter__(self) -> "TrainingPool":
        c = self.components
        target = f"{type(c.task).__module__}.{type(c.task).__name__}"
        log.info("training %s in %d worker processes", ", ".join(self.names), self.workers)
        self.pool = worker_pool(self.workers)
        self.futures = {n: self.pool.submit(_train_one, n, target, asdict(c.task.cfg), asdict(c.specs[n]),
                                            str(c.models_dir), c.seed, c.key(n), c.dir_key) for n in self.names}
        return self

    def __contains__(self, name: str) -> bool:
        return name in self.futures

    def result(self, name: str) -> dict:
        """Model ``name``'s training result, once its worker has finished it."""
        if name not in self.done:
            try:
                self.done[name] = self.futures[name].result()
            except BrokenProcessPool:
                left = sorted(n for n, f in self.futures.items() if not f.done() or f.exception() is not None)
                raise TrainingError(f"a training worker died (killed, or out of memory) while training "
                                    f"{', '.join(left)}; what was trained is kept in {self.components.models_dir} "
                                    f"and an unfinished run resumes when you run the same command again") from None
        return self.done[name]

    def __exit__(self, exc_type, *_):
        # on an error, do not wait for the other models: the workers die with this process, and what they
        # checkpointed resumes on the next run
        self.pool.shutdown(wait=exc_type is None, cancel_futures=exc_type is not None)
        return False
