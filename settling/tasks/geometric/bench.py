"""Benchmark: the released code's shape (a Python loop over contexts) against the batched operator.

``python eval/bench.py`` (or ``eval/evaluate.py experiment=bench``) writes ``bench.json`` and
``figures/bench.png``. Measured, in one run:

- wall time of Table 2 + the 1,200-run sweep: numpy, context by context, central-difference
  gradients as released (``loop``), and the batched torch harness (``batched``); both count
  successes, so the speed-up is over the same results;
- throughput of ``settle`` in context-steps per second at each batch size (best and median of
  ``bench.repeats`` timed passes after one warm-up), and in float32 at the largest batch size only;
- peak resident memory of ``settle`` at each batch size, each in a fresh subprocess (Linux
  VmHWM), so that no allocator cache from another run hides or inflates it.

The default (``configs/experiment/bench.yaml``) is sized to finish in about 2-3 minutes on a loaded
2-core machine: the Python loop runs ``bench.loop_contexts`` = 10 contexts per point and its time is
extrapolated linearly to ``contexts.n`` (flagged in the output), and batch 1e5 is left out (add it
with ``bench.batch_sizes=[100,1000,10000,100000]``). The run states its own wall time and the load
average it ran under, since both move every number here.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import List

import numpy as np
import torch
from scipy.ndimage import gaussian_filter1d

from settling.errors import require
from settling.experiments.evaluator import Experiment
from settling.tasks.geometric.paper import GeometricRunConfig, contexts, paper_task, run_sweep, settling_method, \
    table_methods
from settling.harness import run_methods
from settling.io import write_json
from settling.logs import get_logger
from settling.methods.settling import Settling
from settling.operator import OperatorConfig, settle
from settling.progress import progress
from settling.tasks.geometric import bench_report
from settling.reporting.reporter import Reporter
from settling.tasks import paths
from settling.tasks.geometric.core import make_contexts, waypoint_x
from settling.tasks.geometric.task import GeometricTask

log = get_logger(__name__)


@dataclass
class BenchConfig:
    """What the benchmark measures and how often."""

    batch_sizes: List[int] = field(default_factory=lambda: [100, 1000, 10000])   # settle() throughput at these
    steps: int = 120                 # settling steps per timed pass
    repeats: int = 3                 # timed passes per point after one warm-up: best and median
    loop_contexts: int = 10          # contexts per point the Python-loop reference runs, extrapolated to contexts.n

    def __post_init__(self):
        require(self.repeats >= 1, "repeats", ">= 1", self.repeats)
        require(self.steps >= 1, "steps", ">= 1", self.steps)
        require(len(self.batch_sizes) > 0 and min(self.batch_sizes) >= 1, "batch_sizes", "a non-empty list of values >= 1",
                list(self.batch_sizes))
        require(self.loop_contexts >= 0, "loop_contexts", ">= 0", self.loop_contexts)


@dataclass
class BenchExperimentConfig(GeometricRunConfig):
    bench: BenchConfig = field(default_factory=BenchConfig)


# --- the loop reference: one context at a time, numpy, as released (docs/protocol.md) -------------
X = waypoint_x(40)
START, GOAL = np.array(paths.START), np.array(paths.GOAL)


def _obstacle_energy(s, centres, lam):
    d = np.sqrt(((s[:, None, :] - centres[None]) ** 2).sum(-1) + 1e-8)
    return lam * (np.maximum(0.30 - d, 0.0) ** 2).sum()


def _obstacle_grad(s, centres, lam):
    diff = s[:, None, :] - centres[None]
    d = np.sqrt((diff ** 2).sum(-1) + 1e-8)
    return ((-2.0 * lam * np.maximum(0.30 - d, 0.0) / d)[..., None] * diff).sum(1)


def _valid(s, centres):
    return bool((np.linalg.norm(s[:, None, :] - centres[None], axis=-1) >= 0.27).all())


def loop_settling(centres, seed, sigma, basis, steps=120, lr=0.025, fd=1e-4):
    h = np.zeros(7)
    h[1:6] += np.random.default_rng(seed + 30000).normal(0.0, sigma, 5)
    h0 = h.copy()

    def energy(hh):
        return _obstacle_energy(np.stack((X, basis @ hh), 1), centres, 80.0)

    for _ in range(steps):
        g = np.zeros(7)
        for j in range(1, 6):   # central differences over the 5 interior heights, as released
            e = np.zeros(7)
            e[j] = fd
            g[j] = (energy(h + e) - energy(h - e)) / (2 * fd)
        g[1:6] += 2 * 0.05 * (h - h0)[1:6]
        n = np.linalg.norm(g)
        if n > 2.0:
            g *= 2.0 / n
        h = h - lr * g
        h[0] = h[-1] = 0.0
    return _valid(np.stack((X, basis @ h), 1), centres)


def loop_denoise(centres, seed):
    rng = np.random.default_rng(seed + 10000)
    s = rng.normal(0, 0.9, (40, 2))
    s[:, 0] = X
    s[0], s[-1] = START, GOAL
    scale = 0.9 * 0.45
    for _ in range(100):
        s[:, 1] = gaussian_filter1d(s[:, 1], 1.8, mode="reflect", truncate=4.0)
        g = _obstacle_grad(s, centres, 25.0)
        g[0] += 2 * 30.0 * (s[0] - START)
        g[-1] += 2 * 30.0 * (s[-1] - GOAL)
        s = s - 0.04 * g
        noise = rng.normal(0, scale, (40, 2))
        noise[:, 0] = 0.0
        noise[[0, -1]] = 0.0
        s = s + noise
        scale *= 0.94
        s[0], s[-1] = START, GOAL
    return _valid(s, centres)


def loop_descent(centres, seed):
    rng = np.random.default_rng(seed + 20000)
    s = rng.normal(0, 0.4, (40, 2))
    s[:, 0] = X
    s[0], s[-1] = START, GOAL
    for _ in range(180):
        g = _obstacle_grad(s, centres, 80.0)
        g[0] += 2 * 50.0 * (s[0] - START)
        g[-1] += 2 * 50.0 * (s[-1] - GOAL)
        d2 = s[2:] - 2 * s[1:-1] + s[:-2]
        r = np.zeros_like(s)
        for i in range(1, 39):
            r[i] = sum(c * d2[j] for c, j in ((1, i - 1), (-2, i - 2), (1, i - 3)) if 0 <= j <= 36)
        g += 2 * 2.0 * r
        n = np.linalg.norm(g)
        if n > 3.0:
            g *= 3.0 / n
        s = s - 0.008 * g
        s[0], s[-1] = START, GOAL
    s[:, 1] = gaussian_filter1d(s[:, 1], 2.0, mode="reflect", truncate=4.0)
    s[0], s[-1] = START, GOAL
    return _valid(s, centres)


def loop_reference(cfg, n_contexts: int) -> dict:
    """Table 2 (denoise, descent, settling; the mean needs no compute) and the sweep, one context
    at a time. With ``n_contexts`` < ``contexts.n`` the time is extrapolated linearly to
    ``contexts.n`` contexts (each context costs the same) and flagged."""
    basis = GeometricTask().space.basis.numpy()
    seeds = list(range(cfg.contexts.first_seed, cfg.contexts.first_seed + n_contexts))
    t0 = time.perf_counter()
    counts = {}
    ctx = make_contexts(seeds, cfg.contexts.jitter)
    cs = ctx.centres.numpy()
    counts["denoise"] = sum(loop_denoise(cs[b], s) for b, s in enumerate(seeds))
    counts["descent"] = sum(loop_descent(cs[b], s) for b, s in enumerate(seeds))
    counts["settling"] = sum(loop_settling(cs[b], s, cfg.operator.sigma, basis) for b, s in enumerate(seeds))
    table_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    sweep = []
    points = [(j, cfg.sweep.jitter_sigma) for j in cfg.sweep.jitters] + [(cfg.sweep.sigma_jitter, s) for s in cfg.sweep.sigmas]
    for jitter, sigma in points:
        cs = make_contexts(seeds, jitter).centres.numpy()
        sweep.append(sum(loop_settling(cs[b], s, sigma, basis) for b, s in enumerate(seeds)))
    sweep_s = time.perf_counter() - t0
    full = int(cfg.contexts.n)
    scale = full / n_contexts
    return {"n_contexts": n_contexts, "extrapolated_to": full, "extrapolated": n_contexts < full,
            "measured_s": table_s + sweep_s, "table_s": table_s * scale,
            "sweep_s": sweep_s * scale, "total_s": (table_s + sweep_s) * scale, "counts": counts, "sweep_counts": sweep}


# --- the batched harness and operator ------------------------------------------------------------
def batched_reference(cfg, repeats: int) -> dict:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        task = paper_task(cfg)
        table, _ = run_methods(task, table_methods(cfg, task), contexts(cfg))
        t1 = time.perf_counter()
        sweep = run_sweep(cfg, lambda sigma: settling_method(cfg, task, sigma=sigma))
        t2 = time.perf_counter()
        times.append((t1 - t0, t2 - t1, t2 - t0))
    best = min(times, key=lambda t: t[2])
    return {"table_s": best[0], "sweep_s": best[1], "total_s": best[2],
            "total_s_median": float(np.median([t[2] for t in times])), "repeats": repeats,
            "counts": {k: v["valid"] for k, v in table.items()},
            "sweep_counts": [r["valid"] for r in sweep]}


def _rss_kib(field: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def _settle_inputs(batch: int, dtype: torch.dtype, jitter: float, device: str, op):
    """The analytic operator's inputs for ``batch`` protocol contexts (seeds 0..batch-1)."""
    task = GeometricTask(dtype=dtype, device=device)
    task.space.to(dtype=dtype)
    method = Settling(task.space, task.mean_proposal(), task.analytic_energy(), op)
    space, pin = task.space, task.space.pin
    ctx = make_contexts(range(batch), jitter, dtype=dtype, device=device)
    eps = method.tie_break(ctx, space.interior())    # the operator's own seeded stream, sigma = operator.sigma
    h0 = torch.zeros(batch, space.dim, dtype=dtype, device=device)
    ctx = ctx.with_anchor(h0 + eps)
    return lambda steps: settle(h0, ctx, method.energy, steps=steps, lr=op.lr, tie_break=eps, clip=op.clip, pin=pin)


def throughput(cfg, batch: int, dtype: torch.dtype, steps: int, repeats: int, memory: bool = True) -> dict:
    run = _settle_inputs(batch, dtype, cfg.contexts.jitter, cfg.device, cfg.operator)
    run(steps)                                          # warm-up: allocator, caches
    times = []
    for _ in range(repeats):
        if cfg.device.startswith("cuda"):
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        run(steps)
        if cfg.device.startswith("cuda"):
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    best, median = min(times), float(np.median(times))
    return {"batch": batch, "dtype": str(dtype).replace("torch.", ""), "steps": steps,
            "seconds_best": best, "seconds_median": median,
            "context_steps_per_s": batch * steps / best, "context_steps_per_s_median": batch * steps / median,
            **(peak_memory(batch, dtype, steps, cfg.contexts.jitter, cfg.device) if memory else
               {"peak_rss_mib": None, "settle_peak_over_inputs_mib": None})}


def peak_memory(batch: int, dtype: torch.dtype, steps: int, jitter: float, device: str) -> dict:
    """Peak RSS of one settle() call in a fresh interpreter: total, and over the inputs' baseline.

    The child runs on this process's torch thread count: left at torch's default on a loaded 2-core
    machine, its OpenMP threads oversubscribe the cores and one batch-1e4 child took 67 s instead of 6 s."""
    if device != "cpu":
        return {"peak_rss_mib": None, "settle_peak_over_inputs_mib": None}
    threads = torch.get_num_threads()
    args = json.dumps([batch, str(dtype).replace("torch.", ""), steps, jitter, threads])
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    out = subprocess.run([sys.executable, "-m", "settling.tasks.geometric.bench", "--peak-memory", args],
                         capture_output=True, text=True, timeout=600, env=env)
    if out.returncode != 0:
        return {"peak_rss_mib": None, "settle_peak_over_inputs_mib": None, "error": out.stderr.strip()[-200:]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def _peak_memory_child(args: str) -> None:
    batch, dtype, steps, jitter, *threads = json.loads(args)
    if threads:
        torch.set_num_threads(int(threads[0]))
    run = _settle_inputs(batch, getattr(torch, dtype), jitter, "cpu", OperatorConfig())
    run(1)                                   # import-time and first-call allocations belong to the baseline
    base = _rss_kib("VmRSS")
    Path("/proc/self/clear_refs").write_text("5")   # reset VmHWM to the current RSS
    run(steps)
    peak = _rss_kib("VmHWM")
    print(json.dumps({"peak_rss_mib": peak / 1024, "settle_peak_over_inputs_mib": (peak - base) / 1024}))


def _load() -> list | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


class Bench(Experiment):
    """The benchmark: ``own`` measures everything into ``bench.json``; the report draws it."""

    name = "bench"
    Config = BenchExperimentConfig

    def own(self) -> dict:
        cfg, b = self.cfg, self.cfg.bench
        t_start = time.perf_counter()
        result = {"threads": torch.get_num_threads(), "device": cfg.device,
                  "torch": torch.__version__, "cpus": os.cpu_count(), "load_avg_start": _load()}
        log.info(f"batched harness: Table 2 + 1,200-run sweep, best of {b.repeats} ...")
        result["batched"] = batched_reference(cfg, b.repeats)
        dtype = cfg.torch_dtype
        points = [(int(batch), dtype) for batch in b.batch_sizes]
        if dtype == torch.float64:     # float32 at the largest batch only: what halving the width buys
            points.append((int(max(b.batch_sizes)), torch.float32))
        result["throughput"] = []
        for batch, dt in progress(points, desc="throughput"):
            result["throughput"].append(throughput(cfg, batch, dt, b.steps, b.repeats))
        n_loop = min(int(b.loop_contexts), cfg.contexts.n)
        if n_loop > 0:
            log.info(f"loop reference (numpy, one context at a time, {n_loop} contexts per point"
                     + (f", extrapolated to {cfg.contexts.n}" if n_loop < cfg.contexts.n else "") + ") ...")
            result["loop"] = loop_reference(cfg, n_loop)
            result["speedup_table_plus_sweep"] = result["loop"]["total_s"] / result["batched"]["total_s"]
        result["targets"] = {
            "table_plus_sweep_s <= 2": result["batched"]["total_s"] <= 2.0,
            "float64 batch 1e4 >= 1e6 context-steps/s": any(
                t["batch"] == 10000 and t["dtype"] == "float64" and t["context_steps_per_s"] >= 1e6
                for t in result["throughput"]),
        }
        result["wall_s"] = time.perf_counter() - t_start
        result["load_avg_end"] = _load()
        write_json(self.out_dir / "bench.json", {"experiment": self.name, **result})
        return result

    def report(self, rep: Reporter) -> None:
        bench_report.report(rep, self.metrics, self.cfg.bench)


if __name__ == "__main__" and len(sys.argv) == 3 and sys.argv[1] == "--peak-memory":
    _peak_memory_child(sys.argv[2])
