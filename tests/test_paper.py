"""Fidelity to the paper's released protocol: every count of Table 2 and the 1,200-run sweep.

Expected numbers are the paper's (and the released protocol's, docs/protocol.md), typed in here, not produced by this code.
"""
import json

import numpy as np
import pytest
import torch

from settling.tasks.geometric.paper import contexts, paper_task, run_sweep, settling_method, table_methods
from settling.harness import run_methods
from settling.experiments.evaluator import evaluate, typed

PAPER = {"mean": (0, 0.00000), "denoise": (100, 0.02631), "descent": (0, 0.03022),
         "descent_exact": (5, 0.0007), "settling": (99, 0.00092)}


@pytest.fixture(scope="module")
def paper_cfg():
    from helpers import compose
    return typed(compose("eval", ["experiment=paper"]))


@pytest.fixture(scope="module")
def table(paper_cfg):
    task = paper_task(paper_cfg)
    rows, raw = run_methods(task, table_methods(paper_cfg, task), contexts(paper_cfg))
    return {**rows, "_raw": raw}


@pytest.mark.parametrize("method", list(PAPER))
def test_table2_success_counts_and_smoothness(table, method):
    successes, smooth = PAPER[method]
    assert table[method]["valid"] == successes
    assert table[method]["n"] == 100
    digits = 4 if method == "descent_exact" else 5   # the released protocol gives 0.0007 for the exact variant
    assert round(table[method]["smoothness"], digits) == smooth


def test_single_settling_failure_is_seed_25(table):
    assert table["settling"]["failed_seeds"] == [25]
    clearance = float(table["_raw"]["settling"]["clearance"][25])
    assert round(clearance, 5) == 0.01674


def test_sweep_counts(paper_cfg):
    task = paper_task(paper_cfg)
    rows = run_sweep(paper_cfg, lambda sigma: settling_method(paper_cfg, task, sigma=sigma))
    jitter = [r["valid"] for r in rows if r["sweep"] == "jitter"]
    sigma = [r["valid"] for r in rows if r["sweep"] == "sigma"]
    assert jitter == [100, 100, 99, 99, 97, 98]
    assert sigma == [100, 100, 100, 99, 94, 94]
    assert sum(r["n"] for r in rows) == 1200
    assert all(abs(r["clearance_median"] - 0.0495) < 0.0005 for r in rows if r["sweep"] == "jitter")


def test_evaluate_writes_metrics_and_is_deterministic(compose_cfg, tmp_path):
    overrides = ["experiment=paper", "figures.enabled=false", "contexts.n=20", "sweep.enabled=false"]
    cfg = compose_cfg("eval", overrides)
    a = evaluate(cfg, tmp_path / "a")
    b = evaluate(compose_cfg("eval", overrides), tmp_path / "b")
    ja, jb = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("a", "b"))

    def without_timing(m):   # wall-clock seconds live under "timing" keys, and only there
        if isinstance(m, dict):
            return {k: without_timing(v) for k, v in m.items() if k != "timing"}
        return [without_timing(v) for v in m] if isinstance(m, list) else m
    assert without_timing(ja) == without_timing(jb)
    assert ja["table"]["settling"]["timing"]["wall_s"] > 0
    for method in ("mean", "denoise", "descent", "descent_exact", "settling"):
        row = a["table"][method]
        assert {"valid", "n", "success", "collision_rate", "smoothness", "clearance", "failed_seeds"} <= set(row)
    assert a["ablations"]["frozen"]["valid"] == 0
    assert a["ablations"]["no_tie_break"]["valid"] == 0
    assert (tmp_path / "a" / "table.md").exists() and any((tmp_path / "a" / "tb").iterdir())
    assert b["table"]["settling"]["n"] == 20
    run = ja["run"]                          # what the run ran on: models' rounding differs between machines
    assert run["numpy"] == np.__version__ and run["torch"] == torch.__version__
    assert run["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
