"""The benchmark, on a tiny configuration: it states its own duration and load, flags and scales the
extrapolated loop, measures float32 at one batch size only, and its counts are the harness's."""
import json

import pytest
import torch

from settling.experiments.evaluator import evaluate


@pytest.fixture
def tiny(compose_cfg):
    return compose_cfg("eval", ["experiment=bench", "contexts.n=6", "bench.batch_sizes=[8,16]", "bench.steps=4",
                                "bench.repeats=1", "bench.loop_contexts=2", "sweep.jitters=[0.08]", "sweep.sigmas=[0.3]",
                                "figures.formats=[png]"])


def test_bench_reports_duration_load_and_extrapolation(tiny, tmp_path):
    before = torch.get_num_threads()
    result = evaluate(tiny, tmp_path)
    assert result["threads"] == 1                                     # bench.yaml pins one thread for the run ...
    assert torch.get_num_threads() == before                          # ... and evaluate restores the caller's after
    saved = json.loads((tmp_path / "bench.json").read_text())
    assert saved["wall_s"] > 0 and len(saved["load_avg_start"]) == 3 and len(saved["load_avg_end"]) == 3
    loop = saved["loop"]
    assert loop["extrapolated"] and loop["n_contexts"] == 2 and loop["extrapolated_to"] == 6
    assert loop["total_s"] == pytest.approx(3 * loop["measured_s"])   # linear: 6 contexts / 2 measured
    points = [(t["batch"], t["dtype"]) for t in saved["throughput"]]
    assert points == [(8, "float64"), (16, "float64"), (16, "float32")]
    assert all(t["steps"] == 4 and t["context_steps_per_s"] > 0 for t in saved["throughput"])
    assert all(t["peak_rss_mib"] is not None for t in saved["throughput"])   # the fresh-process probe ran
    # the batched harness counted the same things the loop did: Table 2 on 6 contexts, 2 sweep points
    assert set(saved["batched"]["counts"]) >= {"denoise", "descent", "settling"}
    assert len(saved["batched"]["sweep_counts"]) == len(loop["sweep_counts"]) == 2
    md = (tmp_path / "table.md").read_text()
    assert "extrapolated to 6" in md and "This benchmark's wall time" in md and "load average" in md
    assert "`figures/bench.png`" in md                                # the figure index
