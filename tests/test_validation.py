"""Bad config values are refused up front with one error that names the key (issue: nothing silently
wrong). Each case here exited 0 or died with a traceback before."""
import logging
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from settling.errors import ConfigError
from settling.experiments.train import build_task
from settling.experiments.evaluator import typed
from settling.learning.train import ModelSpec, build_model
from settling.tasks.geometric.task import GeometricTask

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("override, key", [
    ("task.state=foo", "task.state"),
    ("device=gpu0", "device"),
    ("threads=-1", "threads"),
    ("contexts.jitter=nan", "contexts.jitter"),
    ("contexts.jitter=1e9", "contexts.jitter"),
    ("contexts.first_seed=9223372036854775000", "contexts.first_seed"),
    ("operator.sigma=nan", "operator.sigma"),
    ("operator.sigma=inf", "operator.sigma"),
    ("task.lam_obs=inf", "task.lam_obs"),
    ("operator.tie_break=sometimes", "operator.tie_break"),
    ("contexts.n=1000000000", "contexts.n"),
    ("figures.formats=[png,xyz]", "figures.formats"),
])
def test_bad_eval_values_name_their_key(compose_cfg, override, key):
    cfg = compose_cfg("eval", ["experiment=paper", override])
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        typed(cfg)


def check_train_config(cfg) -> None:
    """What ``train/train.py`` checks before it trains: the typed config, the task's config (its class's
    Config) and the model built from its config (sizes, and the memory a batch needs)."""
    spec = typed(cfg)
    task = build_task(spec.task, dtype=spec.torch_dtype, device=spec.device)
    with torch.random.fork_rng():
        build_model(ModelSpec(model=spec.model, trainer=spec.trainer, mining=spec.mining), task, "")


@pytest.mark.parametrize("model, override, key", [
    ("mlp_critic", "model.hidden=0", "model.hidden"),
    ("mlp_proposal", "model.depth=-1", "model.depth"),
    ("mlp_critic", "trainer.batch_size=50000000", "trainer.batch_size"),
    ("mlp_proposal", "task.data.n_contexts=100000000", "task.data.n_contexts"),
    ("mdn", "model.components=0", "model.components"),
])
def test_bad_train_values_name_their_key(compose_cfg, model, override, key):
    check_train_config(compose_cfg("train", [f"model={model}"]))          # the positive control
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        check_train_config(compose_cfg("train", [f"model={model}", override]))


def test_a_legal_value_outside_the_validated_range_is_warned_about_once(compose_cfg, caplog):
    cfg = compose_cfg("eval", ["experiment=paper", "operator.lr=123.0"])

    def check_common(cfg):      # the typed config, then the paper task's check of its operator's ranges
        spec = typed(cfg)
        GeometricTask(spec.task).check_operator(spec.operator)

    with caplog.at_level(logging.WARNING):
        check_common(cfg)
        check_common(cfg)
    hits = [r for r in caplog.records if "operator.lr=123" in r.getMessage()]
    assert len(hits) == 1 and "validated" in hits[0].getMessage()


def test_zero_settling_steps_returns_the_tie_broken_proposal(compose_cfg, tmp_path):
    from settling.experiments.evaluator import evaluate
    m = evaluate(compose_cfg("eval", ["experiment=paper", "operator.steps=0", "contexts.n=5", "sweep.enabled=false",
                                      "figures.enabled=false", "tensorboard=false"]), tmp_path)
    assert m["table"]["settling"]["n"] == 5 and m["table"]["settling"]["grad_evals_per_context"] == 0


def test_slalom_models_dir_that_is_a_file_is_refused_before_any_planning(compose_cfg, tmp_path):
    f = tmp_path / "not_a_dir"
    f.write_text("x")
    cfg = compose_cfg("eval", ["experiment=slalom", f"models_dir={f}"])
    with pytest.raises(ConfigError, match="models_dir"):
        typed(cfg)


def test_slalom_phases_name_only_known_phases(compose_cfg):
    from settling.tasks.slalom.experiment import PHASES
    assert list(typed(compose_cfg("eval", ["experiment=slalom"])).phases) == list(PHASES)     # all, by default
    assert typed(compose_cfg("eval", ["experiment=slalom", "phases=[alignment]"])).phases == ["alignment"]
    with pytest.raises(ConfigError, match="phases.*sensitivity"):
        typed(compose_cfg("eval", ["experiment=slalom", "phases=[sensitivty]"]))


def test_bench_refuses_another_experiment():
    r = subprocess.run([sys.executable, str(REPO / "eval" / "bench.py"), "experiment=paper"], capture_output=True,
                       text=True, cwd=REPO, timeout=120)
    assert r.returncode != 0 and r.stderr.strip().count("\n") == 0 and "experiment=bench" in r.stderr


def test_float32_runs_the_paper_task_in_float32(compose_cfg, tmp_path):
    """dtype reaches the contexts, the state space and the settling: the same counts (the task is not
    that sensitive), but measured quantities differ in their low bits, and the run records float32."""
    from settling.experiments.evaluator import evaluate
    runs = {d: evaluate(compose_cfg("eval", ["experiment=paper", f"dtype={d}", "sweep.enabled=false", "ablations=false",
                                             "figures.enabled=false", "tensorboard=false", "contexts.n=20"]),
                        tmp_path / d) for d in ("float64", "float32")}
    a, b = (runs[d]["table"] for d in ("float64", "float32"))
    assert runs["float32"]["config"]["dtype"] == "float32"
    assert a["settling"]["valid"] == b["settling"]["valid"]
    assert a["settling"]["smoothness"] != b["settling"]["smoothness"]
    assert a["settling"]["smoothness"] == pytest.approx(b["settling"]["smoothness"], rel=0.05)   # 0.5% apart
