"""Bad config values are refused up front with one error that names the key (issue: nothing silently
wrong). Each case here exited 0 or died with a traceback before."""
import logging
import subprocess
import sys
from pathlib import Path

import pytest

from settling.errors import ConfigError
from settling.harness import check_common
from settling.training import check_train_config

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("override, key", [
    ("operator.state=foo", "operator.state"),
    ("device=gpu0", "device"),
    ("threads=-1", "threads"),
    ("contexts.jitter=nan", "contexts.jitter"),
    ("contexts.jitter=1e9", "contexts.jitter"),
    ("contexts.first_seed=9223372036854775000", "contexts.first_seed"),
    ("operator.sigma=nan", "operator.sigma"),
    ("operator.sigma=inf", "operator.sigma"),
    ("operator.lam_obs=inf", "operator.lam_obs"),
    ("operator.tie_break=sometimes", "operator.tie_break"),
    ("contexts.n=1000000000", "contexts.n"),
    ("figures.formats=[png,xyz]", "figures.formats"),
])
def test_bad_eval_values_name_their_key(compose_cfg, override, key):
    cfg = compose_cfg("eval", ["experiment=paper", override])
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        check_common(cfg)


@pytest.mark.parametrize("name, override, key", [
    ("train_critic", "model.hidden=0", "model.hidden"),
    ("train_proposal", "model.depth=-1", "model.depth"),
    ("train_critic", "trainer.batch_size=50000000", "trainer.batch_size"),
    ("train_proposal", "data.n_contexts=100000000", "data.n_contexts"),
    ("train_mdn", "model.components=0", "model.components"),
])
def test_bad_train_values_name_their_key(compose_cfg, name, override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        check_train_config(compose_cfg(name, [override]))


def test_a_legal_value_outside_the_validated_range_is_warned_about_once(compose_cfg, caplog):
    cfg = compose_cfg("eval", ["experiment=paper", "operator.lr=123.0"])
    with caplog.at_level(logging.WARNING):
        check_common(cfg)
        check_common(cfg)
    hits = [r for r in caplog.records if "operator.lr=123" in r.getMessage()]
    assert len(hits) == 1 and "validated" in hits[0].getMessage()


def test_zero_settling_steps_returns_the_tie_broken_proposal(compose_cfg, tmp_path):
    from settling.harness import evaluate
    m = evaluate(compose_cfg("eval", ["experiment=paper", "operator.steps=0", "contexts.n=5", "sweep.enabled=false",
                                      "figures.enabled=false", "tensorboard=false"]), tmp_path)
    assert m["table"]["settling"]["n"] == 5 and m["table"]["settling"]["grad_evals_per_context"] == 0


def test_slalom_models_dir_that_is_a_file_is_refused_before_any_planning(compose_cfg, tmp_path):
    from settling.experiments.slalom import check_slalom_config
    f = tmp_path / "not_a_dir"
    f.write_text("x")
    cfg = compose_cfg("eval", ["experiment=slalom", f"slalom.models_dir={f}"])
    with pytest.raises(ConfigError, match="slalom.models_dir"):
        check_slalom_config(cfg.slalom)


def test_bench_refuses_another_experiment():
    r = subprocess.run([sys.executable, str(REPO / "eval" / "bench.py"), "experiment=paper"], capture_output=True,
                       text=True, cwd=REPO, timeout=120)
    assert r.returncode != 0 and r.stderr.strip().count("\n") == 0 and "experiment=bench" in r.stderr
