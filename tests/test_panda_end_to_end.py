"""``experiment=panda`` end to end on 2 test problems per family (the committed problems 1-3 of each family: 2
test, 1 training original, by the benchmark's own split rule): data, training, every kind of row, metrics and
paths in the layout the README states, each path pinned to its problem's start and goal and judged again here;
then ``split=validation`` on the same models: the held-out training problems, and no test problem."""
import json
import shutil
from pathlib import Path

import pytest
import torch

pytest.importorskip("pybullet")
pytest.importorskip("pytorch_kinematics")
pytest.importorskip("ompl")
from helpers import compose  # noqa: E402

from settling.experiments.evaluator import evaluate  # noqa: E402
from settling.tasks.panda.judge import Judge  # noqa: E402
from settling.tasks.panda.problems import FAMILIES  # noqa: E402
from settling.tasks.panda.task import PandaTask  # noqa: E402

MINI = Path(__file__).parent / "fixtures" / "panda_mini"
RUN = ["predict-straight", "predict-mse", "settle-mse-analytic-tol", "settle-mse-prim-tol",
       "settle-mdn4-prim-tol-verdict4"]


def test_the_panda_experiment_runs_end_to_end_on_two_problems_per_family(tmp_path):
    cache = tmp_path / "cache"
    shutil.copytree(MINI, cache)
    overrides = [
        "experiment=panda_full", f"task.cache_dir={cache}", "task.test_per_family=2", "task.data.heldout=0.3",
        "task.data.variants=1", "task.data.repeats=1", "task.data.planner.max_checks=3000",
        "task.data.planner.workers=1", "reference=false", "progress=false",
        f"run=[{','.join(RUN)}]", "operator.steps=4", "sweep_per_family=1", "sigmas=[0.0]", "examples=0",
        "compute_sweep.sample_steps=[1]", "compute_sweep.starts=[1]", "compute_sweep.settle_fractions=[1.0]",
        "models.mse_set.trainer.steps=5", "models.prim_critic.trainer.steps=4", "models.prim_critic.mining.every=2",
        "models.prim_critic.mining.contexts=2", "models.mse_set.trainer.tensorboard=false",
        "models.mdn_set.trainer.steps=5", "models.mdn_set.trainer.tensorboard=false",
        "models.prim_critic.trainer.tensorboard=false", "train_workers=1", "draws=3",
        "methods.settle-mse-prim-tol.draws=2", "methods.settle-mse-analytic-tol.draws=1",
        "methods.settle-mdn4-prim-tol-verdict4.rounds=2", "alignment_starts=2"]
    cfg = compose("eval", overrides)
    metrics = evaluate(cfg, tmp_path / "run")
    saved = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert saved["test"]["problems"] == 14 and set(saved["test"]["per_family"].values()) == {2}
    for name in RUN:
        assert 0.0 <= saved["overall"][name]["success"] <= 1.0
        assert all(0.0 <= saved["per_family"][f][name]["success"] <= 1.0 for f in FAMILIES)
    rows = saved["overall"]
    assert rows["settle-mse-prim-tol"]["candidates"] == 2                   # a stochastic row draws its own N
    assert rows["settle-mse-analytic-tol"]["candidates"] == 1                 # drawn once: strict is verified
    assert rows["settle-mse-analytic-tol"]["success_verified"] == rows["settle-mse-analytic-tol"]["success"]
    multi = rows["settle-mdn4-prim-tol-verdict4"]
    assert multi["candidates"] == 8                                       # 2 rounds of 4: every start a candidate
    for name in RUN:                                                      # one selection rule for every row
        r = rows[name]
        assert r["success"] <= r["any_of_n"] and r["success_verified"] <= r["any_of_n"]
        assert r["seconds_per_problem"] > 0 and r["fine_judge"]["resolution"] == 0.005
        assert 0 <= r["fine_judge"]["valid"] <= r["n"]
        assert r["valid"] - r["fine_judge"]["valid_to_invalid"] + r["fine_judge"]["invalid_to_valid"] == \
            r["fine_judge"]["valid"]
    for name in ("settle-mse-prim-tol", "settle-mdn4-prim-tol-verdict4"):   # the rows that pick: every rule counted
        r = rows[name]
        assert r["select"] == ["max_term"] and set(r["by_select"]) == {"energy", "max_term", "max_term,energy"}
        assert r["by_select"]["max_term"] == {"strict": r["valid"], "verified": r["verified"]["valid"]}
    al = saved["alignment"]                          # the learned Settling rows only, on 1 problem per family
    assert saved["phase_problems"]["alignment"] == 7 and set(al) == {"settle-mse-prim-tol",
                                                                     "settle-mdn4-prim-tol-verdict4"}
    for name, paths in (("settle-mse-prim-tol", 7), ("settle-mdn4-prim-tol-verdict4", 14)):
        a = al[name]
        assert a["paths"] == paths and a["lemma"]["steps"] == paths          # 4 steps, every 10th: the first
        assert a["lemma"]["lipschitz"] == "exact" and a["lemma"]["L"]["n"] == paths
        assert a["regions"]["contact"] + a["regions"]["margin"] + a["regions"]["free"] == paths
        assert set(a["by_term"]) == {"constraint_vs_barrier", "quality_vs_tension", "total_vs_analytic"}
    task = PandaTask(typed_task(cfg), progress=False)
    ctx = task.contexts("test")
    with Judge() as judge:
        for name in RUN:
            paths = torch.load(tmp_path / "run" / "paths" / f"{name}.pt", map_location="cpu", weights_only=True)
            w = paths["waypoints"]
            assert paths["problem"] == [task.problem(ctx, i).id for i in range(14)]
            assert w.dtype == torch.float64 and w.shape == (14, task.t.waypoints, 7)
            for i in range(14):
                prob = task.problem(ctx, i)
                assert torch.allclose(w[i, 0], torch.tensor(prob.start, dtype=torch.float64))
                assert torch.allclose(w[i, -1], torch.tensor(prob.goal, dtype=torch.float64))
                judge.set_scene(prob)
                assert judge.check(w[i].numpy()).valid == bool(paths["valid"][i])   # the saved verdict is the judge's
    assert metrics["headline"].startswith("success on 14 test problems")
    # the validation split: the same models, reused, on the training problems held out of training
    val = evaluate(compose("eval", overrides + ["split=validation", f"models_dir={tmp_path / 'run' / 'models'}",
                                                "alignment_per_family=0", "select=[energy]"]), tmp_path / "val")
    r = json.loads((tmp_path / "val" / "metrics.json").read_text())["overall"]["settle-mdn4-prim-tol-verdict4"]
    assert r["select"] == ["energy"]                                        # the pick is the rule's own count
    assert r["by_select"]["energy"] == {"strict": r["valid"], "verified": r["verified"]["valid"]}
    assert val["alignment"] == {} and val["phase_problems"]["alignment"] == 0   # 0: off
    data = task.training_set()[0]
    held = sum(h and d["copy"] == 0 for h, d in zip(data["heldout"].tolist(), data["problems"]))   # originals
    assert val["split"] == "validation" and val["test"]["problems"] == held > 0
    assert val["headline"].startswith(f"success on {held} validation problems")
    # a sampler alone: its best-of-N picks by the score model, which is loaded though no method of run needs it
    models = f"models_dir={tmp_path / 'run' / 'models'}"
    one = evaluate(compose("eval", overrides + ["split=validation", models, "run=[sample-mdn]", "phases=[]"]),
                   tmp_path / "one")
    assert one["overall"]["sample-mdn"]["candidates"] == 16 and "prim_critic" in one["training"]   # candidates: 16
    # the analyses compose the same task: on the run above, each writes its numbers into its own run folder
    task_keys = [o for o in overrides if o.startswith(("task.", "operator."))] + ["progress=false"]

    def analysis(name, *args):
        return evaluate(compose("eval", [f"experiment={name}", *task_keys, *args]), tmp_path / name)

    built = analysis("panda_data")["training_set"]
    assert built["problems"] == len(data["problems"]) and built["valid"] == len(data["paths"])
    ref = analysis("panda_refine", f"source={tmp_path / 'run'}", "row=predict-mse", "split=test")["refine"]
    assert ref["problems"] == 14 and ref["waypoints"] == 31
    assert ref["before"] == int(torch.load(tmp_path / "run" / "paths" / "predict-mse.pt", weights_only=True)["valid"].sum())
    assert ref["after"] == ref["before"] + ref["gained"] - ref["lost"]
    modes = analysis("panda_modes", f"source={tmp_path / 'run'}", "row=predict-mse", "plans=2", "per_family=1",
                     "figures.enabled=false")["modes"]
    assert modes["counts"]["overall"]["problems"] == 7 and len(modes["problems"]) == 7
    trial = analysis("panda_energy_trials", "per_family=1")["trial"]
    assert trial["n"] == 7 and 0 <= trial["valid"] <= 7
    bench = analysis("panda_energy_bench", "problems=2", "starts=1", "repeats=1")["bench"]
    assert bench["paths"] == 2 and bench["energy_and_gradient_s"] > 0
    crit = analysis("panda_energy_bench", "problems=2", "starts=1", "repeats=1", "energy=critic",
                    f"models_dir={tmp_path / 'run' / 'models'}")["bench"]
    assert crit["energy"] == "critic" and crit["configurations"] == 2 * (15 * 4 - 1)   # 4 substeps, no ends
    # a row's saved candidates picked again: the run's own rule gives the run's strict count back
    for row in ("settle-mdn4-prim-tol-verdict4", "settle-mse-prim-tol"):
        again = analysis("panda_select", f"source={tmp_path / 'run'}", f"row={row}", "split=test",
                         f"models_dir={tmp_path / 'run' / 'models'}", "select=[energy]")["select"]
        assert again["same_as_run"] and again["run_strict"] == saved["overall"][row]["valid"]
        assert again["candidates"] == saved["overall"][row]["candidates"]
        assert again["strict"] == again["by_select"]["energy"]["strict"] == \
            saved["overall"][row]["by_select"]["energy"]["strict"]
        assert again["by_select"]["max_term"]["verified"] == saved["overall"][row]["by_select"]["max_term"]["verified"]
        assert again["strict"] <= again["any_of_n"] == round(saved["overall"][row]["any_of_n"] * 14)
    fine = analysis("panda_select", f"source={tmp_path / 'run'}", "row=settle-mdn4-prim-tol-verdict4", "split=test",
                    f"models_dir={tmp_path / 'run' / 'models'}", "score_substeps=8", "score_ends=16")["select"]
    multi = saved["overall"]["settle-mdn4-prim-tol-verdict4"]
    assert (fine["substeps"], fine["ends"]) == (8, 16) and fine["strict"] <= fine["any_of_n"]
    assert fine["any_of_n"] == round(multi["any_of_n"] * 14)            # the verdicts are the run's, whatever the grid


def typed_task(cfg):
    from settling.experiments.evaluator import typed
    return typed(cfg).task
