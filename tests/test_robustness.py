"""Bad input and bad luck give one clear line, and nothing is silently wrong (issue 12).

Each test drives the failure it guards against (a damaged cache file, a rerun into an existing run
directory, an interrupt, runs that cannot be pooled, ...) and checks the behaviour, and that the
good path still works beside it. Models and data are tiny; the file runs in about a minute on two
CPU cores.
"""
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import compose, one_error_line, preflight_error, required_overrides, run_script, tensors_equal

import settling.io
import settling.learning.checkpoints
from settling import cache as data_cache
from settling.errors import CheckpointError, ConfigError, DataError, Interrupted, TrainingError
from settling.experiments import train as train_experiment
from settling.experiments.evaluator import evaluate, typed
from settling.io import write_json
from settling.learning.checkpoints import load_model, save_checkpoint
from settling.models.proposal import MLPProposal
from settling.reporting.aggregate import aggregate, summary_lines
from settling.tasks.geometric.data import DataConfig, load_or_build
from settling.tasks.geometric.task import GeometricTask

ROOT = Path(__file__).resolve().parents[1]
TRAIN = ["task=geometric"]           # python train/train.py task=geometric model=<model>
QUIET = ["trainer.tensorboard=false", "trainer.progress=false", "trainer.threads=1"]
SMALL = ["task.data.n_contexts=64", "task.data.heldout_contexts=16", "task.data.candidates_per_context=24",
         "model.hidden=16", "trainer.batch_size=32"]
LEARNED_EVAL = ["experiment=learned", "figures.enabled=false", "tensorboard=false", "heldout.n=5",
                "lipschitz_iters=2", "sweep.enabled=false", "threads=1", "samplers=[]"]
MODELS = {"proposal": "mlp_proposal", "critic": "mlp_critic"}
SPACE = GeometricTask().space          # the paper task's state space (spline heights)
TINY_PROPOSAL = {"_target_": "settling.models.proposal.MLPProposal", **GeometricTask().model_kwargs(), "hidden": 8}


def _train_cfg(kind, cache, *extra):
    return compose("train", [*TRAIN, f"model={MODELS[kind]}", *QUIET, *SMALL, f"task.data.cache_dir={cache}", *extra])


def train(cfg, out_dir) -> dict:
    """What ``python train/train.py`` runs into its run directory: the typed config, then the one trainer."""
    return train_experiment.Train(typed(cfg), Path(out_dir)).run()


def _tiny_proposal():
    from hydra.utils import instantiate
    return instantiate(TINY_PROPOSAL)


def _strict_json(text):
    def refuse(token):
        raise ValueError(f"bare {token} in JSON")
    return json.loads(text, parse_constant=refuse)


def _run(script, *args, timeout=300):
    return subprocess.run([sys.executable, str(ROOT / script), *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)


pytestmark = pytest.mark.usefixtures("one_thread")



@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture
def readonly_dir(tmp_path):
    """A directory this process cannot create files in. Root ignores permission bits, so as root
    this is /sys, which refuses new entries even to root."""
    if os.geteuid() != 0:
        d = tmp_path / "readonly"
        d.mkdir()
        d.chmod(0o555)
        yield d
        d.chmod(0o755)
        return
    probe = Path("/sys") / "settling-write-probe"
    try:
        probe.mkdir()
    except OSError:
        yield Path("/sys")
        return
    probe.rmdir()
    pytest.skip("running as root and /sys is writable: no read-only directory to test with")


# --- item 1: aggregation only pools runs that can be pooled, and prints n from the data ----------------
@pytest.fixture(scope="module")
def runs(tmp_path_factory, cache):
    """Tiny proposals and critics for training seeds 0 and 1, evaluated on small context sets."""
    out = tmp_path_factory.mktemp("runs")
    ck = {}
    for seed in (0, 1):
        for kind in ("proposal", "critic"):
            d = out / f"{kind}_s{seed}"
            train(_train_cfg(kind, cache, f"seed={seed}", "trainer.steps=20"), d)
            ck[kind, seed] = d / "checkpoints" / "last.pt"

    def learned(name, seed, *extra):
        cfg = compose("eval", [*LEARNED_EVAL, f"models.mse.checkpoint={ck['proposal', seed]}",
                                f"models.critic.checkpoint={ck['critic', seed]}", *extra])
        in_memory[name] = evaluate(cfg, out / name)
        return out / name

    in_memory = {}

    paths = {"a0": learned("a0", 0, "contexts.n=5"), "a1": learned("a1", 1, "contexts.n=5"),
             "b0": learned("b0", 0, "contexts.n=8", "contexts.first_seed=50", "contexts.jitter=0.15"),
             "a0_again": learned("a0_again", 0, "contexts.n=5")}
    for name, n in (("paper5", 5), ("paper8", 8)):
        evaluate(compose("eval", ["experiment=paper", f"contexts.n={n}", "sweep.enabled=false", "ablations=false",
                                   "figures.enabled=false", "tensorboard=false", "threads=1"]), out / name)
        paths[name] = out / name
    paths["in_memory"] = in_memory
    return paths


def _metrics(path):
    return json.loads((path / "metrics.json").read_text())


def test_aggregate_pools_matching_runs_and_prints_n_from_the_data(runs, tmp_path):
    agg = aggregate([_metrics(runs["a0"]), _metrics(runs["a1"])], names=["a0", "a1"])
    assert agg["n_runs"] == 2 and agg["contexts"] == {"first_seed": 0, "n": 5, "jitter": 0.08}
    assert agg["grid"]["mlp.critic"]["n"] == 5 and agg["heldout"]["mlp.critic"]["n"] == 5
    text = "\n".join(summary_lines(_metrics(runs["paper5"]), agg))
    assert "over 2 training seed(s)" in text and "5 contexts (seeds 0-4, jitter 0.08)" in text
    assert "/100" not in text                                  # nothing is out of a fixed 100
    assert "| learned Settling (MSE + critic) |" in text and "/5 |" in text
    assert "Paper column is left empty" in text               # these are not the paper's 100 contexts
    # eval/main.py aggregates the metrics evaluate() returns, before any JSON round trip: the same result.
    mem = aggregate([runs["in_memory"]["a0"], runs["in_memory"]["a1"]], names=["a0", "a1"])
    assert mem["grid"] == agg["grid"] and mem["contexts"] == agg["contexts"]
    with pytest.raises(ConfigError, match="contexts.n"):
        aggregate([runs["in_memory"]["a0"], runs["in_memory"]["b0"]], names=["a0", "b0"])


def test_aggregate_cli_refuses_runs_over_different_contexts(runs, tmp_path):
    r = run_script("eval/aggregate.py", runs["a0"], runs["b0"], "--out", tmp_path)
    line = one_error_line(r, "contexts.n", code=2)
    assert "contexts.first_seed" in line and "contexts.jitter" in line
    assert not (tmp_path / "aggregate.json").exists()


def test_aggregate_refuses_the_same_checkpoints_twice(runs, tmp_path):
    with pytest.raises(ConfigError, match=r"mse models trained with the same record and seed \(0\)"):
        aggregate([_metrics(runs["a0"]), _metrics(runs["a0_again"])], names=["a0", "a0_again"])
    # The same training record and seed under other paths is the same model: refused too.
    moved = _metrics(runs["a0"])
    for name, path in (("mse", "/elsewhere/proposal.pt"), ("critic", "/elsewhere/critic.pt")):
        moved["config"]["models"][name]["checkpoint"] = path
        moved["training"][name]["checkpoint"] = path
    with pytest.raises(ConfigError, match=r"same record and seed \(0\)"):
        aggregate([_metrics(runs["a0"]), moved], names=["a0", "copy"])
    # A training record that differs in more than the seed is not "another training seed".
    other = _metrics(runs["a1"])
    other["training"]["critic"]["record"]["model"]["margin"] = 2.0
    with pytest.raises(ConfigError, match=r"critic models .* model\.margin"):
        aggregate([_metrics(runs["a0"]), other], names=["a0", "a1"])


def test_aggregate_cli_bad_files_give_one_line(runs, tmp_path):
    broken = tmp_path / "broken"
    broken.mkdir()
    text = (runs["a1"] / "metrics.json").read_text()
    (broken / "metrics.json").write_text(text[: len(text) // 2])
    one_error_line(run_script("eval/aggregate.py", runs["a0"], broken, "--out", tmp_path), str(broken / "metrics.json"),
                    "not valid JSON", code=2)
    one_error_line(run_script("eval/aggregate.py", runs["a0"], runs["a1"], "--paper", runs["a0"], "--out", tmp_path),
                    "experiment=learned, not paper", code=2)
    one_error_line(run_script("eval/aggregate.py", runs["a0"], runs["a1"], "--paper", runs["paper8"], "--out", tmp_path),
                    "contexts.n", code=2)
    assert not (tmp_path / "aggregate.json").exists()
    ok = run_script("eval/aggregate.py", runs["a0"], runs["a1"], "--paper", runs["paper5"], "--out", tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert "| Mean-seeking aggregate (analytic) | 0/5 |" in ok.stdout and "| Settling (analytic) | 5/5 |" in ok.stdout
    _strict_json((tmp_path / "aggregate.json").read_text())


def test_a_run_stopped_after_its_rows_leaves_metrics_that_name_their_config(runs, tmp_path, monkeypatch):
    """A run that dies after its rows (here in its report) leaves metrics.json with the rows and the config that
    ran, but no run record; the aggregate refuses such an unfinished learned run in one line."""
    done = _metrics(runs["a0"])
    ck = {name: done["config"]["models"][name]["checkpoint"] for name in ("mse", "critic")}
    cfg = compose("eval", [*LEARNED_EVAL, f"models.mse.checkpoint={ck['mse']}", f"models.critic.checkpoint={ck['critic']}",
                           "contexts.n=5"])

    def broken_report(*args, **kwargs):
        raise RuntimeError("the report failed")

    monkeypatch.setattr("settling.experiments.evaluator.Reporter", broken_report)
    with pytest.raises(RuntimeError, match="the report failed"):
        evaluate(cfg, tmp_path / "stopped")
    left = _metrics(tmp_path / "stopped")
    def valid(m):
        return {kind: {name: row["valid"] for name, row in rows.items()} for kind, rows in m["grid"].items()}

    assert "run" not in left and left["config"] == done["config"] and valid(left) == valid(done)
    one_error_line(run_script("eval/aggregate.py", runs["a1"], tmp_path / "stopped", "--out", tmp_path),
                   "did not finish", code=2)


# --- item 2: the data cache checks itself -----------------------------------------------------------
def _small_data(tmp_path):
    return DataConfig(n_contexts=40, heldout_contexts=10, candidates_per_context=16, cache_dir=str(tmp_path))


def _cache_file(tmp_path, kind):
    (f,) = Path(tmp_path).glob(f"{kind}-*.pt")
    return f


def _halve(d):
    d["train"] = {k: v[: len(v) // 2] if isinstance(v, torch.Tensor) else v for k, v in d["train"].items()}


def _scale(d):
    d["train"]["targets"] = d["train"]["targets"] * 2


@pytest.mark.parametrize("damage", ["half_rows", "scaled_targets", "truncated", "empty", "random_bytes", "old_format"])
def test_a_damaged_data_cache_is_named_and_rebuilt(tmp_path, capfd, damage):
    cfg = _small_data(tmp_path)
    fresh = load_or_build(cfg, SPACE, "proposal")
    f = _cache_file(tmp_path, "proposal")
    good = f.read_bytes()
    if damage in ("half_rows", "scaled_targets", "old_format"):
        d = torch.load(f, weights_only=True)
        if damage == "half_rows":
            _halve(d)
        elif damage == "scaled_targets":
            _scale(d)
        else:
            del d["checksum"]
        torch.save(d, f)
    else:
        f.write_bytes({"truncated": good[: len(good) // 2], "empty": b"",
                       "random_bytes": np.random.default_rng(0).bytes(4096)}[damage])
    capfd.readouterr()
    data = load_or_build(cfg, SPACE, "proposal")
    err = capfd.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("warning:") and str(f) in lines[0] and "rebuilding" in lines[0], err
    assert tensors_equal(data["train"], fresh["train"]) and tensors_equal(data["heldout"], fresh["heldout"])
    assert f.read_bytes() == good                               # rebuilt bit for bit: the builder is deterministic
    load_or_build(cfg, SPACE, "proposal")
    assert capfd.readouterr().err == ""                         # now valid: no warning


def test_a_cache_file_of_another_spec_is_detected(tmp_path, capfd):
    a, b = _small_data(tmp_path), _small_data(tmp_path)
    b.n_contexts = 20
    load_or_build(a, SPACE, "proposal")
    fa = _cache_file(tmp_path, "proposal")
    shutil.copy(fa, tmp_path / "a.bak")
    fresh_b = load_or_build(b, SPACE, "proposal")
    fb = next(p for p in tmp_path.glob("proposal-*.pt") if p != fa)
    shutil.copy(tmp_path / "a.bak", fb)                         # b's name, a's contents
    capfd.readouterr()
    again = load_or_build(b, SPACE, "proposal")
    err = capfd.readouterr().err
    assert str(fb) in err and "n_contexts=40, expected 20" in err
    assert tensors_equal(again["train"], fresh_b["train"])


def test_refusing_mode_says_how_to_rebuild(tmp_path):
    path = tmp_path / "x.pt"
    spec = {"kind": "test", "n": 3}
    data_cache.cached(path, spec, lambda: {"x": torch.arange(3)})
    path.write_bytes(b"\0" * 10)
    with pytest.raises(DataError, match="delete it") as err:
        data_cache.cached(path, spec, lambda: {"x": torch.arange(3)}, rebuild_invalid=False)
    assert str(path) in str(err.value)


def test_an_unwritable_cache_directory_is_one_line(tmp_path, readonly_dir):
    cfg = _small_data(readonly_dir / "cache")
    with pytest.raises(DataError, match=r"task\.data\.cache_dir") as err:
        load_or_build(cfg, SPACE, "proposal")
    assert str(readonly_dir / "cache") in str(err.value)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(DataError, match=str(blocker)):
        load_or_build(_small_data(blocker / "cache"), SPACE, "critic")
    r = _run("train/train.py", *TRAIN, *QUIET, *SMALL, "trainer.steps=2", f"task.data.cache_dir={readonly_dir / 'cache'}",
             f"hydra.run.dir={tmp_path / 'run'}")
    one_error_line(r, str(readonly_dir), "task.data.cache_dir", code=2)


def test_slalom_demonstrations_use_the_checked_cache(tmp_path, capfd):
    from settling.tasks.slalom.data import evaluation_set
    cfg = compose("eval", ["experiment=slalom_full", "task.k_max=3", "task.train_ks=[2,3]", "eval.ks=[2,3]", "eval.n=3",
                            "sensitivity_k=2", "task.planner.operator.steps=20", "progress=false",
                            f"task.data.cache_dir={tmp_path}"])
    spec = typed(cfg)
    first = spec.eval.first_seed + 2 * spec.eval.seed_stride      # the evaluation seeds of K = 2
    seeds = list(range(first, first + spec.eval.n))
    ctx, demos = evaluation_set(spec.task, 2, seeds, progress=False)
    (f,) = tmp_path.glob("slalom-eval-*.pt")
    good = f.read_bytes()
    d = torch.load(f, weights_only=True)
    d["demos"]["length"] = d["demos"]["length"] * 0.5          # shorter "shortest paths": would skew every ratio
    torch.save(d, f)
    capfd.readouterr()
    ctx2, demos2 = evaluation_set(spec.task, 2, seeds, progress=False)
    err = capfd.readouterr().err
    assert str(f) in err and "checksum" in err
    assert tensors_equal(demos2, demos) and f.read_bytes() == good
    f.write_bytes(good[:100])
    capfd.readouterr()
    evaluation_set(spec.task, 2, seeds, progress=False)
    assert "unreadable" in capfd.readouterr().err and f.read_bytes() == good


# --- items 3, 4, 5, 7 and SIGINT: training runs -------------------------------------------------------
def test_rerun_into_an_existing_run_is_refused_unless_asked(tmp_path, cache):
    run = tmp_path / "run"
    train(_train_cfg("proposal", cache, "trainer.steps=30"), run)
    ckpt = run / "checkpoints" / "last.pt"
    before, metrics_before = ckpt.read_bytes(), (run / "train_metrics.json").read_text()
    with pytest.raises(ConfigError, match=r"already exists \(step 30\)") as err:
        train(_train_cfg("proposal", cache, "trainer.steps=5"), run)
    assert "trainer.overwrite=true" in str(err.value) and "trainer.resume=true" in str(err.value)
    assert ckpt.read_bytes() == before and (run / "train_metrics.json").read_text() == metrics_before
    with pytest.raises(ConfigError, match="contradict"):
        train(_train_cfg("proposal", cache, "trainer.steps=5", "trainer.resume=true",
                                  "trainer.overwrite=true"), run)
    res = train(_train_cfg("proposal", cache, "trainer.steps=5", "trainer.overwrite=true"), run)
    assert res["steps"] == 5 and torch.load(ckpt, weights_only=True)["meta"]["step"] == 5
    # overwrite is not a training setting: the overwritten run resumes under overwrite=false.
    assert train(_train_cfg("proposal", cache, "trainer.steps=8", "trainer.resume=true"), run)["steps"] == 8


def test_resume_below_the_checkpoint_step_is_refused_and_leaves_the_metrics(tmp_path, cache):
    run = tmp_path / "run"
    train(_train_cfg("proposal", cache, "trainer.steps=30"), run)
    metrics = run / "train_metrics.json"
    ckpt = run / "checkpoints" / "last.pt"
    before, ck_before = metrics.read_text(), ckpt.read_bytes()
    assert _strict_json(before)["heldout"] and _strict_json(before)["final_loss"] is not None
    with pytest.raises(ConfigError, match=r"trainer.steps=10 is below .* \(30\)"):
        train(_train_cfg("proposal", cache, "trainer.steps=10", "trainer.resume=true"), run)
    assert metrics.read_text() == before and ckpt.read_bytes() == ck_before
    # Exactly at the checkpoint's step: already done, the metrics are returned as they are.
    res = train(_train_cfg("proposal", cache, "trainer.steps=30", "trainer.resume=true"), run)
    assert res == json.loads(before) and metrics.read_text() == before and ckpt.read_bytes() == ck_before
    # ... and if the metrics file was lost, it is rebuilt from the checkpoint, not written empty.
    metrics.unlink()
    res = train(_train_cfg("proposal", cache, "trainer.steps=30", "trainer.resume=true"), run)
    assert res["steps"] == 30 and res["heldout"] == json.loads(before)["heldout"]
    assert res["final_loss"] == json.loads(before)["final_loss"]


def test_a_second_training_in_the_same_directory_is_refused(tmp_path, cache):
    fcntl = pytest.importorskip("fcntl")
    run = tmp_path / "run"
    lock = run / "checkpoints" / ".lock"
    lock.parent.mkdir(parents=True)
    with open(lock, "a+") as held:                           # another training holds the run
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(TrainingError, match="another training .* is running in"):
            train(_train_cfg("proposal", cache, "trainer.steps=3"), run)
    assert not (run / "checkpoints" / "last.pt").exists()
    assert train(_train_cfg("proposal", cache, "trainer.steps=3"), run)["steps"] == 3


def test_concurrent_checkpoint_writers_do_not_share_a_temp_file(tmp_path, monkeypatch):
    path = tmp_path / "checkpoints" / "last.pt"
    real_replace, calls = os.replace, {"n": 0}

    def replace_after_a_rival(src, dst):
        calls["n"] += 1
        if calls["n"] == 1:   # another process writes and publishes its checkpoint while we are about to
            save_checkpoint(path, _tiny_proposal(), TINY_PROPOSAL, {"seed": 1}, {"step": 2})
        return real_replace(src, dst)

    monkeypatch.setattr(settling.io.os, "replace", replace_after_a_rival)   # the atomic writer checkpoints use
    save_checkpoint(path, _tiny_proposal(), TINY_PROPOSAL, {"seed": 0}, {"step": 1})
    monkeypatch.undo()
    assert calls["n"] == 2
    assert load_model(path, MLPProposal)[1]["meta"]["step"] == 1   # ours, published last
    assert sorted(p.name for p in path.parent.iterdir()) == ["last.pt"]


def _patch_training_forward(monkeypatch, on_call):
    """Wrap the proposal's forward: ``on_call(n, out)`` sees the n-th call in training mode (one per
    step; evaluation runs in eval mode) and returns what the model outputs."""
    real, calls = MLPProposal.forward, {"n": 0}

    def forward(self, context):
        out = real(self, context)
        if self.training:
            calls["n"] += 1
            out = on_call(calls["n"], out)
        return out

    monkeypatch.setattr(MLPProposal, "forward", forward)


def test_nan_before_any_checkpoint_says_none_was_written(tmp_path, cache, monkeypatch):
    _patch_training_forward(monkeypatch, lambda n, out: out * float("nan") if n >= 3 else out)
    with pytest.raises(TrainingError) as err:
        train(_train_cfg("proposal", cache, "trainer.steps=40", "trainer.ckpt_every=10"), tmp_path)
    msg = str(err.value)
    assert "step 2" in msg and "no checkpoint was written" in msg and "step 10" in msg and "none" not in msg
    assert not (tmp_path / "checkpoints" / "last.pt").exists()


def test_sigint_saves_a_checkpoint_that_resumes_bit_identically(tmp_path, cache, monkeypatch):
    N, extra = 16, ["trainer.steps=16", "trainer.ckpt_every=5", "trainer.eval_every=4"]
    train(_train_cfg("proposal", cache, *extra), tmp_path / "full")

    def ctrl_c_during_step_7(n, out):
        if n == 7:
            os.kill(os.getpid(), signal.SIGINT)
        return out

    _patch_training_forward(monkeypatch, ctrl_c_during_step_7)
    run = tmp_path / "interrupted"
    handler = signal.getsignal(signal.SIGINT)
    try:
        train(_train_cfg("proposal", cache, *extra), run)
    except KeyboardInterrupt:   # (a bare KeyboardInterrupt would also end the pytest session)
        pytest.fail("SIGINT escaped from training as a bare KeyboardInterrupt")
    except Interrupted as err:
        assert "interrupted at step 7; checkpoint saved" in str(err) and "trainer.resume=true" in str(err)
    else:
        pytest.fail("the SIGINT did not stop training")
    monkeypatch.undo()
    assert signal.getsignal(signal.SIGINT) is handler          # the caller's handler is restored
    assert torch.load(run / "checkpoints" / "last.pt", weights_only=True)["meta"]["step"] == 7
    assert train(_train_cfg("proposal", cache, *extra, "trainer.resume=true"), run)["steps"] == N
    a = torch.load(tmp_path / "full" / "checkpoints" / "last.pt", weights_only=True)
    b = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    assert tensors_equal(a["state_dict"], b["state_dict"]) and tensors_equal(a["trainer"], b["trainer"])
    fresh = train(_train_cfg("proposal", cache, "trainer.steps=7"), tmp_path / "seven")["steps"]
    assert fresh == 7 and not tensors_equal(
        torch.load(tmp_path / "seven" / "checkpoints" / "last.pt", weights_only=True)["state_dict"], a["state_dict"])


def test_sigint_on_the_command_line_is_one_line(tmp_path, cache):
    run = tmp_path / "run"
    p = subprocess.Popen([sys.executable, str(ROOT / "train" / "train.py"), *TRAIN, *QUIET, *SMALL,
                          f"task.data.cache_dir={cache}",
                          "trainer.steps=100000000", "trainer.ckpt_every=20", f"hydra.run.dir={run}"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ckpt = run / "checkpoints" / "last.pt"
    deadline = time.monotonic() + 240    # a safety net only: the test waits for the first checkpoint
    while not ckpt.exists() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert ckpt.exists(), "the training never wrote its first checkpoint"
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=240)
    r = subprocess.CompletedProcess(p.args, p.returncode, out, err)
    line = one_error_line(r, "interrupted at step", "trainer.resume=true", code=130)
    step = int(line.split("interrupted at step ")[1].split(";")[0])
    assert torch.load(ckpt, weights_only=True)["meta"]["step"] == step >= 20


# --- the command line: '+' keys, model keys, unwritable directories ------------------------------------
@pytest.mark.parametrize("config, arg, needle", [
    ("eval", "+contxts.n=3", "contxts"),
    ("eval", "+foo=1", "foo"),
    ("eval", "+operator.stepz=3", "operator.stepz"),
    ("train", "+foo=1", "foo"),
    ("train", "+trainer.stepz=3", "trainer.stepz"),
])
def test_plus_keys_outside_the_schema_are_errors(capsys, config, arg, needle):
    # the check eval/evaluate.py (config "eval") and train/train.py ("train") run first, in this process
    one_error_line(preflight_error(capsys, config, arg), needle, "unknown config key", code=2)


def test_unknown_key_check_accepts_every_shipped_config(tmp_path):
    # The typed config (settling.config.build) is the unknown-key check: every shipped config passes it.
    for path in sorted((ROOT / "configs" / "experiment").glob("*.yaml")):
        typed(compose("eval", [f"experiment={path.stem}", *required_overrides(path.stem, tmp_path)]))
    for model in sorted(p.stem for p in (ROOT / "configs" / "model").glob("*.yaml")):   # every model and task file
        typed(compose("train", ["task=geometric", f"model={model}"]))
    for task in sorted(p.stem for p in (ROOT / "configs" / "task").glob("*.yaml")):
        typed(compose("train", [f"task={task}"]))
    with pytest.raises(ConfigError, match="did you mean 'contexts'"):
        typed(compose("eval", ["+contxts.n=3"]))


@pytest.mark.parametrize("arg, needle", [("model.activation=foo", "model.activation"), ("+model.foo=1", "model.foo")])
def test_a_model_that_cannot_be_built_is_one_line(tmp_path, cache, arg, needle):
    r = _run("train/train.py", *TRAIN, *QUIET, *SMALL, f"task.data.cache_dir={cache}", "trainer.steps=2",
             f"hydra.run.dir={tmp_path / 'run'}", arg)
    one_error_line(r, needle, code=2)


def test_unwritable_output_directories_are_one_line(tmp_path, cache, readonly_dir, capsys):
    target = readonly_dir / "run"
    r = preflight_error(capsys, "train", *TRAIN, *QUIET, *SMALL, f"task.data.cache_dir={cache}", "trainer.steps=2",
                        f"hydra.run.dir={target}")                        # train/train.py's first check
    one_error_line(r, str(target), code=2)
    r = run_script("eval/main.py", "--no-figures", "--out", readonly_dir / "main")
    one_error_line(r, str(readonly_dir / "main"), code=2)
    # Inside the task (the run directory exists, but its checkpoints/ cannot be made): the path is named.
    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoints").write_text("not a directory")
    r = _run("train/train.py", *TRAIN, *QUIET, *SMALL, f"task.data.cache_dir={cache}", "trainer.steps=2",
             f"hydra.run.dir={run}")
    one_error_line(r, str(run / "checkpoints"), code=2)


# --- checkpoints ------------------------------------------------------------------------------------
def test_damaged_checkpoints_are_refused(tmp_path, cache):
    run = tmp_path / "p"
    train(_train_cfg("proposal", cache, "trainer.steps=3"), run)
    good = run / "checkpoints" / "last.pt"
    load_model(good, MLPProposal)                                # the positive control
    payload = torch.load(good, weights_only=True)
    no_model = {k: v for k, v in payload.items() if k != "model"}   # the entry that rebuilds the model
    torch.save(no_model, tmp_path / "no_model.pt")
    with pytest.raises(CheckpointError, match="'model'") as err:
        load_model(tmp_path / "no_model.pt", MLPProposal)
    assert "python train/train.py" in str(err.value)
    nan = dict(payload, state_dict={k: torch.full_like(v, float("nan")) for k, v in payload["state_dict"].items()})
    torch.save(nan, tmp_path / "nan.pt")
    with pytest.raises(CheckpointError, match="non-finite"):
        load_model(tmp_path / "nan.pt", MLPProposal)
    one_inf = {k: v.clone() for k, v in payload["state_dict"].items()}
    last = list(one_inf)[-1]
    one_inf[last].view(-1)[0] = float("inf")
    torch.save(dict(payload, state_dict=one_inf), tmp_path / "inf.pt")
    with pytest.raises(CheckpointError, match=last):
        load_model(tmp_path / "inf.pt", MLPProposal)


# --- strict JSON ------------------------------------------------------------------------------------
def test_write_json_writes_null_and_flags_non_finite_values(tmp_path):
    import settling.experiments.evaluator
    assert settling.experiments.evaluator.write_json is write_json            # every writer goes through it
    obj = {"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": torch.tensor([-math.inf, 2.0])},
           "e": np.float64("nan"), "ok": 3, "path": tmp_path}
    write_json(tmp_path / "m.json", obj)
    text = (tmp_path / "m.json").read_text()
    m = _strict_json(text)
    assert "NaN" not in text and "Infinity" not in text
    assert m["a"] is None and m["b"] == [1.0, None] and m["c"]["d"] == [None, 2.0] and m["e"] is None
    assert m["ok"] == 3 and m["path"] == str(tmp_path)
    assert m["nonfinite"] == {"a": "nan", "b[1]": "inf", "c.d[0]": "-inf", "e": "nan"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]   # no temp file left
    write_json(tmp_path / "clean.json", {"x": 1.5})
    assert "nonfinite" not in _strict_json((tmp_path / "clean.json").read_text())


def test_train_metrics_are_strict_json(tmp_path, cache, monkeypatch):
    real = MLPProposal.forward

    def nan_when_evaluated(self, context):   # training steps stay finite; the held-out metrics are NaN
        out = real(self, context)
        return out if self.training else out * float("nan")

    monkeypatch.setattr(MLPProposal, "forward", nan_when_evaluated)
    res = train(_train_cfg("proposal", cache, "trainer.steps=2"), tmp_path)
    assert math.isnan(res["heldout"]["mse"])
    m = _strict_json((tmp_path / "train_metrics.json").read_text())
    assert m["heldout"]["mse"] is None and m["final_loss"] is not None
    assert m["nonfinite"] == {f"heldout.{k}": "nan" for k in res["heldout"]}


def test_aggregate_reports_the_samplers_every_run_evaluated(runs):
    import copy
    a0, a1 = copy.deepcopy(_metrics(runs["a0"])), copy.deepcopy(_metrics(runs["a1"]))
    row = {"valid": 4, "n": 5, "smoothness": 0.001, "net_evals_per_context": 50.0}
    for m, k in ((a0, 4), (a1, 2)):
        m["samplers"] = {"ddpm": {**row, "valid": k}}
        m["heldout"]["samplers"] = {"ddpm": {**row, "valid": k + 1}}
    a1["samplers"]["predict-mdn-flat"] = dict(row)                    # only one run has it: not pooled
    agg = aggregate([a0, a1], names=["a0", "a1"])
    assert set(agg["samplers"]) == {"ddpm"}
    assert agg["samplers"]["ddpm"]["valid"]["values"] == [4, 2] and agg["samplers"]["ddpm"]["n"] == 5
    text = "\n".join(summary_lines(None, agg))
    assert "| ddpm (50 net evals / context) | 3 [2, 4]/5 |" in text and "predict-mdn-flat" not in text


def test_latest_points_at_the_newest_run_and_not_at_a_part_of_a_job(tmp_path):
    """runs/<name>/latest follows the newest run; a main job's parts (latest=False) leave it alone."""
    cfg = compose("eval", ["experiment=paper", "figures.enabled=false", "tensorboard=false"])
    runs = tmp_path / "runs" / "paper"
    evaluate(cfg, runs / "a")
    assert (runs / "latest").resolve() == (runs / "a").resolve()
    evaluate(cfg, runs / "b")
    assert (runs / "latest").resolve() == (runs / "b").resolve()
    job = tmp_path / "runs" / "main" / "t"
    evaluate(cfg, job / "paper", latest=False)
    assert not (job / "latest").exists() and not (job / "latest").is_symlink()
    (tmp_path / "elsewhere").mkdir()
    evaluate(cfg, tmp_path / "elsewhere" / "c")         # outside a runs/ folder: no link is made
    assert not (tmp_path / "elsewhere" / "latest").exists()
