"""The slalom path refuses bad values before any work, never reuses a stale model, resumes an interrupted
one, honours its dtype, and leaves no worker behind (each case was a late refusal, a silent error, a
traceback or an orphan before). Models here train for a few steps on 24 contexts."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from helpers import tensors_equal

from settling.errors import CheckpointError, ConfigError, Interrupted
from settling.experiments.evaluator import evaluate
from settling.models.proposal import MLPProposal

ROOT = Path(__file__).resolve().parents[1]
TINY = ["experiment=slalom_full", "task.k_max=3", "task.train_ks=[2]", "eval.ks=[2]", "sensitivity_k=2", "eval.n=4",
        "eval.n_crowded=4", "task.reference_classes=8", "task.data.contexts=24", "task.data.heldout=6", "draws=1",
        "sigmas=[0.1]", "task.planner.operator.steps=60", "alignment_contexts=2", "alignment_steps=4",
        "progress=false", "tensorboard=false", "figures.enabled=false", "sweep_contexts=2",
        "steps_sweep=[2,4]", "compute_sweep.sample_steps=[]", "compute_sweep.starts=[]",
        "compute_sweep.settle_fractions=[]", "compute_sweep.small=[]", "task.pairs.candidates_per_context=16",
        "models.comp_critic.mining.every=5", "models.comp_critic.mining.contexts=4", "train_workers=1",
        "methods.settle-mdn4-comp-k100.operator.steps=4", "methods.settle-mdn4-comp-k100.starts=2",
        *[f"models.{m}.trainer.{k}" for m in ("mse_set", "mdn_set", "comp_critic")
          for k in ("steps=10", "tensorboard=false", "ckpt_every=5")]]


def _cfg(compose_cfg, tmp_path, *extra):
    return compose_cfg("eval", [*TINY, f"task.data.cache_dir={tmp_path / 'cache'}", *extra])


@pytest.mark.parametrize("override, key", [
    ("methods.settle-mdn4-comp-k100.starts=0", "methods.settle-mdn4-comp-k100.starts"),
    ("methods.settle-mdn4-comp-k100.starts=1.5", "methods.settle-mdn4-comp-k100.starts"),
    ("compute_sweep.starts=[0]", "compute_sweep.starts"),
    ("sigmas=[-0.1]", "sigmas"),
    ("sweep_contexts=0", "sweep_contexts"),
    ("sweep_contexts=-3", "sweep_contexts"),
    ("alignment_contexts=0", "alignment_contexts"),
    ("models.mse_set.model.hidden=0", "models.mse_set.model.hidden"),
    ("models.mdn_set.model.components=0", "models.mdn_set.model.components"),
    ("run=[]", "run"),
    ("train_seed=-1", "train_seed"),
    ("eval.first_seed=-1000000", "eval.first_seed"),
    ("device=cuda", "device"),
])
def test_bad_values_are_refused_before_any_model_trains(compose_cfg, tmp_path, override, key):
    cfg = _cfg(compose_cfg, tmp_path, "run=[predict-mse,settle-mdn4-comp-k100]", override)
    with pytest.raises(ConfigError, match=key.replace(".", r"\.").replace("[", r"\[")):
        evaluate(cfg, tmp_path / "run")
    assert not (tmp_path / "run" / "models").exists() and not (tmp_path / "cache").exists()


def test_a_quoted_home_in_models_dir_is_expanded(compose_cfg, tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    evaluate(_cfg(compose_cfg, tmp_path, "run=[predict-mse]", "models_dir='~/m'"), tmp_path / "run")
    assert (tmp_path / "home" / "m" / "mse_set" / "checkpoints" / "last.pt").exists()
    assert not (tmp_path / "run" / "~").exists() and not Path("~").exists()


def test_float32_is_not_float64(compose_cfg, tmp_path):
    """The dtype reaches the contexts and the settling (models train in float32 either way): the settled
    paths differ in their low bits, and metrics.json says which dtype ran."""
    runs = {}
    for dtype in ("float64", "float32"):
        runs[dtype] = evaluate(_cfg(compose_cfg, tmp_path, "run=[settle-mse-analytic-fixed]", f"dtype={dtype}",
                                    "operator.steps=60",
                                    f"models_dir={tmp_path / 'models'}"), tmp_path / f"run_{dtype}")
    assert runs["float32"]["config"]["dtype"] == "float32"
    rows = {d: next(iter(m["per_k"].values()))["methods"]["settle-mse-analytic-fixed"] for d, m in runs.items()}
    assert rows["float64"]["valid"] >= 1                                  # some valid path to measure
    p50 = {d: r["length_ratio_valid"]["p50"] for d, r in rows.items()}
    assert p50["float32"] != p50["float64"] and p50["float32"] == pytest.approx(p50["float64"], rel=1e-4)


def test_a_critic_mined_with_a_retrained_sampler_is_not_reused(compose_cfg, tmp_path):
    """comp_critic's negatives come from settle-mdn4-comp-k100, which draws from mdn_set: after mdn_set is
    retrained differently, the old critic is refused, naming the mining record. A new label or trial count of
    the mining method changes nothing the critic depends on: it is reused."""
    models = tmp_path / "models"
    evaluate(_cfg(compose_cfg, tmp_path, "run=[settle-mdn4-comp-k100]", f"models_dir={models}"), tmp_path / "a")
    stamp = (models / "comp_critic" / "checkpoints" / "last.pt").stat().st_mtime_ns
    evaluate(_cfg(compose_cfg, tmp_path, "run=[settle-mdn4-comp-k100]", f"models_dir={models}",
                  "++methods.settle-mdn4-comp-tol.trials=99", "methods.settle-mdn4-comp-tol.label=renamed"),
             tmp_path / "a2")
    assert (models / "comp_critic" / "checkpoints" / "last.pt").stat().st_mtime_ns == stamp
    import shutil
    shutil.rmtree(models / "mdn_set")
    with pytest.raises(CheckpointError, match=r"comp_critic.*trained under another record.*mining"):
        evaluate(_cfg(compose_cfg, tmp_path, "run=[settle-mdn4-comp-k100]", f"models_dir={models}",
                      "models.mdn_set.model.hidden=16"), tmp_path / "b")


def test_an_interrupted_model_resumes_on_a_plain_rerun_bit_identically(compose_cfg, tmp_path, monkeypatch):
    evaluate(_cfg(compose_cfg, tmp_path, "run=[predict-mse]", f"models_dir={tmp_path / 'full'}"), tmp_path / "a")
    real, calls = MLPProposal.forward, {"n": 0}

    def forward(self, context):                      # Ctrl-C during training step 7 (evaluation runs in eval mode)
        if self.training:
            calls["n"] += 1
            if calls["n"] == 7:
                os.kill(os.getpid(), signal.SIGINT)
        return real(self, context)

    monkeypatch.setattr(MLPProposal, "forward", forward)
    models = tmp_path / "interrupted"
    with pytest.raises(Interrupted, match="rerun the same command to resume it"):
        evaluate(_cfg(compose_cfg, tmp_path, "run=[predict-mse]", f"models_dir={models}"), tmp_path / "b")
    monkeypatch.undo()
    ckpt = models / "mse_set" / "checkpoints" / "last.pt"
    assert torch.load(ckpt, weights_only=True)["meta"]["step"] == 7
    evaluate(_cfg(compose_cfg, tmp_path, "run=[predict-mse]", f"models_dir={models}"), tmp_path / "c")
    a = torch.load(tmp_path / "full" / "mse_set" / "checkpoints" / "last.pt", weights_only=True)
    b = torch.load(ckpt, weights_only=True)
    assert b["meta"]["step"] == 10 and tensors_equal(a["state_dict"], b["state_dict"])


def test_a_truncated_training_record_is_named_not_a_traceback(compose_cfg, tmp_path, caplog):
    models = tmp_path / "models"
    evaluate(_cfg(compose_cfg, tmp_path, "run=[predict-mse]", f"models_dir={models}"), tmp_path / "a")
    record = models / "mse_set" / "train_metrics.json"
    record.write_text(record.read_text()[:40])
    m = evaluate(_cfg(compose_cfg, tmp_path, "run=[predict-mse]", f"models_dir={models}"), tmp_path / "b")
    assert m["training"]["mse_set"]["reused"] and m["training"]["mse_set"]["steps"] is None
    assert any(str(record) in r.getMessage() and "unreadable" in r.getMessage() for r in caplog.records)


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split(") ")[1].startswith("Z"))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the workers' parent-death signal is Linux's")
def test_kill_9_of_the_main_process_leaves_no_worker_training(tmp_path):
    """Two models train in two worker processes; SIGKILL of the main process ends both within seconds."""
    args = [sys.executable, str(ROOT / "eval" / "evaluate.py"), *TINY, f"task.data.cache_dir={tmp_path / 'cache'}",
            "run=[predict-mse,predict-mdn]", "train_workers=2", "models.mse_set.trainer.steps=100000000",
            "models.mdn_set_k16.trainer.steps=100000000", f"hydra.run.dir={tmp_path / 'run'}"]
    p = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        ckpts = [tmp_path / "run" / "models" / m / "checkpoints" / "last.pt" for m in ("mse_set", "mdn_set_k16")]
        deadline = time.monotonic() + 300        # a safety net only: the test waits for both workers' checkpoints
        while not all(c.exists() for c in ckpts) and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert all(c.exists() for c in ckpts), "the workers never checkpointed"
        workers = [c for c in _children(p.pid) if _alive(c)]
        tree = workers + [g for w in workers for g in _children(w)]
        assert len(workers) >= 2
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=60)
        deadline = time.monotonic() + 60
        while any(_alive(w) for w in tree) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(w) for w in tree), "a worker outlived the main process"
    finally:
        if p.poll() is None:
            p.kill()
