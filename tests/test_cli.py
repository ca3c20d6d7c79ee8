"""The command line: bad input gives one line naming the problem and a non-zero exit."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import one_error_line, preflight_error

ROOT = Path(__file__).resolve().parents[1]


def run_eval(*args):
    return subprocess.run([sys.executable, str(ROOT / "eval" / "evaluate.py"), *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=300)


@pytest.mark.parametrize("arg, needle", [
    ("operatr.steps=5", "operatr"),
    ("operator.stepz=5", "stepz"),
    ("operator.steps=-5", "operator.steps"),
    ("operator.sigma=-0.1", "operator.sigma"),
    ("operator.lr=0", "lr"),
    ("contexts.n=0", "contexts.n"),
    ("operator.steps=abc", "abc"),
])
def test_bad_config_gives_one_line_error(capsys, arg, needle):
    one_error_line(preflight_error(capsys, "eval", arg), needle, code=2)


def test_the_script_itself_gives_the_one_line_error():
    one_error_line(run_eval("operator.stepz=5"), "stepz", code=2)


def test_every_experiment_config_composes_and_names_an_experiment_class(compose_cfg):
    from settling.experiments.evaluator import Experiment
    from settling.experiments.evaluator import experiment_class
    for path in sorted((ROOT / "configs" / "experiment").glob("*.yaml")):
        cfg = compose_cfg("eval", [f"experiment={path.stem}"])
        cls = experiment_class(cfg)
        assert issubclass(cls, Experiment) and cls.__module__.startswith("settling.tasks.") and cfg.name


def test_an_unknown_experiment_lists_the_valid_ones():
    r = run_eval("experiment=nope")
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert r.returncode != 0 and len(lines) == 1
    names = sorted(p.stem for p in (ROOT / "configs" / "experiment").glob("*.yaml"))
    assert all(n in lines[0] for n in names)


def test_training_help_shows_the_config_and_not_the_eval_groups():
    r = subprocess.run([sys.executable, str(ROOT / "train" / "train.py"), "--help"], capture_output=True,
                       text=True, cwd=ROOT, timeout=300)
    # the training config's keys, one per line (key = value  # what it is)
    assert r.returncode == 0 and "trainer.steps = " in r.stdout and "model = " in r.stdout
    assert "experiment:" not in r.stdout and "Configuration groups" not in r.stdout


def test_the_one_training_entry_point_refuses_an_unknown_model():
    r = subprocess.run([sys.executable, str(ROOT / "train" / "train.py"), "model=gan"], capture_output=True,
                       text=True, cwd=ROOT, timeout=300)
    assert r.returncode != 0 and r.stderr.strip().startswith("error:") and "proposal" in r.stderr


def test_multirun_job_folders_are_named_after_their_overrides(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "train" / "train.py"), "-m", "task=geometric", "model=mlp_proposal",
                        "seed=0,1", "trainer.steps=2", "trainer.progress=false", "trainer.tensorboard=false",
                        "task.data.n_contexts=8", "task.data.heldout_contexts=2",
                        f"task.data.cache_dir={tmp_path / 'cache'}", f"hydra.sweep.dir={tmp_path / 'sweep'}"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    jobs = sorted(p.name for p in (tmp_path / "sweep").iterdir() if p.is_dir())
    assert len(jobs) == 2 and all("seed=" in j and "cache" not in j for j in jobs)


PANDA_ANALYSES = ["panda_data", "panda_modes", "panda_refine", "panda_energy_trials", "panda_energy_bench",
                  "panda_select"]


@pytest.mark.parametrize("args, needle", [
    (["experiment=panda_energy_trials", "per_family=0"], "per_family"),
    (["experiment=panda_energy_bench", "starts=0"], "starts"),
    (["experiment=panda_energy_bench", "problems=176"], "problems"),
    (["experiment=panda_energy_bench", "energy=learned"], "energy must be"),
    (["experiment=panda_energy_bench", "energy=critic", "models_dir=no/such/models"], "models_dir must be"),
    (["experiment=panda_refine", "source=x", "factor=0"], "factor"),
    (["experiment=panda_refine", "source=no/such/run"], "no paths file"),
    (["experiment=panda_modes"], "source must be"),
    (["experiment=panda_modes", "source=no/such/run", "plans=1"], "plans"),
    (["experiment=panda_modes", "source=no/such/run", "family=kitchen"], "family"),
    (["experiment=panda_modes", "source=no/such/run"], "no paths file"),
    (["experiment=panda_select", "source=no/such/run"], "no paths file"),
    (["experiment=panda", "select=[bogus]"], "select must be a non-empty list"),
    (["experiment=panda", "select=[]"], "select must be a non-empty list"),
    (["experiment=panda", "score_substeps=0"], "score_substeps must be >= 1"),
    (["experiment=panda", "score_ends=-1"], "score_ends must be >= 0"),
    (["experiment=panda", "+methods.settle-mdn8nearest8-prim-tol.select=[energy]"], "methods.settle-mdn8nearest8-prim-tol.select")])
def test_the_panda_analyses_refuse_bad_input_in_one_line(capsys, args, needle):
    one_error_line(preflight_error(capsys, "eval", *args), needle, code=2)


def test_panda_select_refuses_a_row_without_saved_candidates_or_models_in_one_line(capsys, tmp_path):
    """A row saved before candidates were (or one that drew once) has nothing to pick again; the score model must
    be there to score them."""
    run = tmp_path / "run"
    (run / "paths").mkdir(parents=True)
    torch.save({"problem": ["box/0001"], "waypoints": torch.zeros(1, 16, 7), "valid": torch.ones(1, dtype=torch.bool)},
               run / "paths" / "settle-mdn8nearest8-prim-tol.pt")
    one_error_line(preflight_error(capsys, "eval", "experiment=panda_select", f"source={run}"),
                   "row must be a row that picked among candidates", code=2)
    torch.save({"problem": ["box/0001"], "waypoints": torch.zeros(1, 16, 7), "valid": torch.ones(1, dtype=torch.bool),
                "candidate_states": torch.zeros(1, 2, 98), "candidate_valid": torch.ones(1, 2, dtype=torch.bool),
                "candidate_grade": torch.zeros(1, 2)}, run / "paths" / "settle-mdn8nearest8-prim-tol.pt")
    one_error_line(preflight_error(capsys, "eval", "experiment=panda_select", f"source={run}",
                                   f"models_dir={tmp_path / 'none'}"), "models_dir must be the run's models", code=2)


@pytest.mark.parametrize("name", PANDA_ANALYSES)
def test_the_panda_analyses_take_experiment_keys_and_refuse_an_unknown_one_in_one_line(capsys, name):
    one_error_line(preflight_error(capsys, "eval", f"experiment={name}", "task.no_such_key=1"), "no_such_key", code=2)


@pytest.mark.parametrize("name", PANDA_ANALYSES)
def test_an_analysis_reads_the_experiments_values_not_the_code_defaults(compose_cfg, name):
    """One source for a key: each analysis composes experiment=panda. The task YAML sets the critic's near misses
    (the dataclass default has none) and the operator YAML its line search; the analyses read both."""
    from settling.config import plain
    from settling.tasks.panda.config import PandaConfig
    panda = plain(compose_cfg("eval", ["experiment=panda"]))
    mine = plain(compose_cfg("eval", [f"experiment={name}", "operator.steps=7"]))
    assert PandaConfig().pairs.near_sigmas == [] and mine["task"]["pairs"]["near_sigmas"] == [0.03, 0.08]
    assert mine["operator"] == {**panda["operator"], "steps": 7} and mine["task"] == panda["task"]
    assert mine["name"] == name and mine["_target_"] != panda["_target_"]


def test_the_refinement_keeps_every_waypoint_and_adds_the_segments_evenly():
    from settling.tasks.panda.analyses import finer
    paths = torch.randn(3, 5, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    assert torch.equal(finer(paths, 1), paths)
    fine = finer(paths, 3)
    assert fine.shape == (3, 13, 7) and torch.allclose(fine[:, ::3], paths, atol=1e-15)
    steps = torch.diff(fine, dim=1).reshape(3, 4, 3, 7)          # each old segment's three equal pieces
    assert torch.allclose(steps, steps[:, :, :1].expand_as(steps), atol=1e-12)


def test_the_modes_call_a_problem_split_where_two_valid_paths_have_an_invalid_mean():
    from settling.tasks.panda import modes

    def around(side):                               # start (-3, 0) to goal (3, 0), by (0, side) on the way
        return np.array([[-3.0, 0.0], [0.0, side], [3.0, 0.0]])

    def valid(path):                                # an obstacle: the unit disc at the origin, waypoints only
        return bool((np.linalg.norm(path, axis=1) > 1).all())

    both = modes.classify([around(2.0), around(-2.0)], valid)
    assert both["split"] is True and both["mean_valid"] is False
    assert both["pairs"] == [(0, 1, False, 4.0)]
    one_way = modes.classify([around(2.0), around(1.5), around(3.0)], valid)
    assert one_way["split"] is False and one_way["mean_valid"] is True and len(one_way["pairs"]) == 3
    assert modes.classify([around(2.0)], valid)["split"] is None
    rows = [{"family": "cage", "split": True, "mean_valid": False, "method_valid": False},
            {"family": "cage", "split": False, "mean_valid": True, "method_valid": True},
            {"family": "box", "split": None, "mean_valid": None, "method_valid": True}]
    counts = modes.tally(rows)
    assert counts["cage"] == {"problems": 2, "with_two_plans": 2, "split": 1, "mean_invalid": 1, "method_valid": 1,
                              "method_valid_where_split": 0, "method_valid_where_agree": 1, "agree": 1}
    assert counts["overall"]["problems"] == 3 and counts["overall"]["method_valid"] == 2


@pytest.mark.parametrize("target, needle", [
    ("os.system", "must name an experiment class of this package"),
    ("settling.harness.RunConfig", "is not an experiment"),
    ("settling.tasks.slalom.experiment.Nope", "is not an importable experiment"),
])
def test_only_this_packages_experiment_classes_run_from_a_config(target, needle):
    from settling.errors import ConfigError
    from settling.experiments.evaluator import experiment_class
    with pytest.raises(ConfigError, match=needle):
        experiment_class({"_target_": target})


def test_a_target_that_is_not_an_experiment_is_one_line():
    r = run_eval("experiment=paper", "_target_=os.system")
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert r.returncode != 0 and len(lines) == 1 and "os.system" in lines[0] and "Traceback" not in r.stderr
