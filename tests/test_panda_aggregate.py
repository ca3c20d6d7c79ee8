"""Panda runs pooled over training seeds (issue 42): strict and verified counts per seed and their mean, and the
paired exact McNemar test, against scipy's binomial test; runs that cannot be pooled are refused in one line."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import one_error_line, run_script
from scipy.stats import binomtest

from settling.errors import ConfigError
from settling.tasks.panda.aggregate import aggregate_panda, as_metrics, summary_lines
from settling.stats import mcnemar_exact

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("b,c", [(0, 0), (3, 0), (26, 15), (31, 16), (7, 7), (0, 12), (100, 80)])
def test_mcnemar_exact_is_scipys_two_sided_binomial_test(b, c):
    want = 1.0 if b + c == 0 else binomtest(b, b + c, 0.5).pvalue
    assert mcnemar_exact(b, c) == pytest.approx(want, rel=1e-12)


def _run(tmp_path, seed, verdicts: dict, problems, folder=None, rows=None, **config):
    d = tmp_path / (folder or f"s{seed}")
    (d / "paths").mkdir(parents=True)
    overall = {}
    for m, v in verdicts.items():
        v = torch.tensor(v, dtype=torch.bool)
        torch.save({"problem": problems, "waypoints": torch.zeros(len(v), 3, 7), "valid": v}, d / "paths" / f"{m}.pt")
        overall[m] = {"valid": int(v.sum()), "n": len(v), "verified": {"valid": int(v.sum()) + 1},
                      **(rows or {}).get(m, {})}
    (d / "metrics.json").write_text(json.dumps({"experiment": "panda", "overall": overall, "run": {"command": "x"},
                                                "config": {"train_seed": seed, "run": list(verdicts), **config}}))
    return d


def test_counts_per_seed_and_mcnemar_per_seed(tmp_path):
    probs = [f"box/{i:04d}" for i in range(6)]
    a = _run(tmp_path, 0, {"settle-mdn8nearest8-prim-tol": [1, 1, 1, 1, 0, 0], "sample-ddpm": [1, 0, 0, 0, 0, 1]}, probs)
    b = _run(tmp_path, 1, {"settle-mdn8nearest8-prim-tol": [1, 1, 1, 0, 0, 0], "sample-ddpm": [1, 1, 1, 0, 0, 0]}, probs)
    runs = [json.loads((d / "metrics.json").read_text()) for d in (a, b)]
    agg = aggregate_panda(runs, ["a", "b"], [a, b])
    assert agg["methods"]["settle-mdn8nearest8-prim-tol"]["strict"] == [4, 3]
    assert agg["methods"]["settle-mdn8nearest8-prim-tol"]["strict_mean"] == 3.5
    assert agg["methods"]["sample-ddpm"]["verified"] == [3, 4]
    assert agg["mcnemar"]["sample-ddpm"][0] == {"wins": 3, "losses": 1, "p": mcnemar_exact(3, 1)}
    assert agg["mcnemar"]["sample-ddpm"][1] == {"wins": 0, "losses": 0, "p": 1.0}
    r = subprocess.run([sys.executable, "eval/aggregate.py", str(a), str(b), "--out", str(tmp_path / "agg")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "agg" / "aggregate.json").read_text())["seeds"] == [0, 1]
    assert (tmp_path / "agg" / "per_family.png").stat().st_size > 0
    assert "did not finish" not in r.stderr
    # A run killed after some rows (its provisional metrics.json: the config, no run record) gives those rows,
    # with a warning; one without its config (written before runs recorded it) is refused in one line.
    m = load(b)
    del m["run"]
    (b / "metrics.json").write_text(json.dumps(m))
    r = run_script("eval/aggregate.py", a, b, "--out", tmp_path / "agg2")
    assert r.returncode == 0 and "did not finish" in r.stderr and str(b / "metrics.json") in r.stderr, r.stderr
    assert json.loads((tmp_path / "agg2" / "aggregate.json").read_text())["methods"]["sample-ddpm"]["strict"] == [2, 3]
    del m["config"]
    (b / "metrics.json").write_text(json.dumps(m))
    one_error_line(run_script("eval/aggregate.py", a, b, "--out", tmp_path / "agg3"), str(b / "metrics.json"),
                   "has no config", code=2)


def test_per_family_counts_come_from_the_paths_and_the_finer_judge_is_counted(tmp_path):
    """Each row's strict verdicts are grouped by the family in its problems' names, for an added row too; the verdicts
    the finer judge changes (either way) and the recorded seconds per problem are kept per seed."""
    probs = ["box/0001", "box/0002", "cage/0001", "cage/0002", "cage/0003"]
    fine = {"settle-mdn8nearest8-prim-tol": {"fine_judge": {"valid_to_invalid": 2, "invalid_to_valid": 1},
                                             "seconds_per_problem": 1.5}}
    a = _run(tmp_path, 0, {"settle-mdn8nearest8-prim-tol": [1, 1, 0, 1, 0], "sample-ddpm": [0, 1, 0, 0, 0]}, probs,
             rows=fine)
    b = _run(tmp_path, 1, {"settle-mdn8nearest8-prim-tol": [1, 0, 1, 1, 1], "sample-ddpm": [0, 0, 0, 0, 1]}, probs)
    extra = _run(tmp_path, 1, {"sample-ibc": [1, 1, 1, 0, 0]}, probs, folder="ibc1")
    extra0 = _run(tmp_path, 0, {"sample-ibc": [0, 0, 0, 0, 1]}, probs, folder="ibc0")
    agg = aggregate_panda([load(a), load(b)], ["a", "b"], [a, b],
                          added=[(load(extra0), extra0, "x"), (load(extra), extra, "x")])
    fam = agg["per_family"]
    assert (fam["box"]["n"], fam["cage"]["n"]) == (2, 3)
    assert fam["box"]["strict"]["settle-mdn8nearest8-prim-tol"] == [2, 1]
    assert fam["cage"]["strict"]["settle-mdn8nearest8-prim-tol"] == [1, 3]
    assert fam["box"]["strict"]["sample-ibc@x"] == [0, 2] and fam["cage"]["strict"]["sample-ibc@x"] == [1, 1]
    head = agg["methods"]["settle-mdn8nearest8-prim-tol"]
    assert head["fine_changed"] == [3, None] and head["seconds_per_problem"] == [1.5, None]
    means = as_metrics(agg)                                   # the figure's input: the means in one run's shape
    assert means["per_family"]["cage"]["settle-mdn8nearest8-prim-tol"]["success"] == pytest.approx(4 / 6)
    assert means["overall"]["sample-ddpm"]["success"] == pytest.approx(1 / 5)       # 1 and 1 of 5
    text = "\n".join(summary_lines(agg))
    assert "| box (2) | cage (3) |" in text and "| 0.75 | 0.67 |" in text            # (2 + 1) / 2 / 2, (1 + 3) / 2 / 3
    other = _run(tmp_path, 1, {"sample-ibc": [1, 1, 1, 0, 0]}, ["box/0001"] + probs[2:] + ["cage/0004"],
                 folder="other")
    with pytest.raises(ConfigError, match="per family"):
        aggregate_panda([load(a), load(b)], ["a", "b"], [a, b],
                        added=[(load(extra0), extra0, "x"), (load(other), other, "x")])
    boxes = _run(tmp_path, 1, {"sample-ibc": [1, 1]}, probs[:2], folder="boxes")          # no cage problems
    with pytest.raises(ConfigError, match="lack the cage problems"):
        aggregate_panda([load(a), load(b)], ["a", "b"], [a, b],
                        added=[(load(extra0), extra0, "x"), (load(boxes), boxes, "x")])


def test_runs_that_cannot_be_pooled_are_refused(tmp_path):
    probs = ["box/0001"]
    a = _run(tmp_path, 0, {"settle-mdn8nearest8-prim-tol": [1]}, probs, candidates=16)
    b = _run(tmp_path, 1, {"settle-mdn8nearest8-prim-tol": [1]}, probs, candidates=8)
    runs = [json.loads((d / "metrics.json").read_text()) for d in (a, b)]
    with pytest.raises(ConfigError, match="candidates"):
        aggregate_panda(runs, ["a", "b"], [a, b])
    with pytest.raises(ConfigError, match="repeat"):
        aggregate_panda([runs[0], runs[0]], ["a", "a2"], [a, a])


def load(d):
    return json.loads((d / "metrics.json").read_text())


def test_a_later_run_adds_its_rows_to_the_run_of_its_seed(tmp_path):
    """A row evaluated later beside a seed's run (its own method config) joins that seed as <row>@<tag>, paired
    with the headline by its own paths; another task, a seed not aggregated, or a name taken is refused."""
    probs = [f"box/{i:04d}" for i in range(4)]
    task = {"task": {"waypoints": 16}, "split": "test"}
    a = _run(tmp_path, 0, {"settle-mdn8nearest8-prim-tol": [1, 1, 0, 0], "sample-ibc": [0, 0, 0, 0]}, probs, **task)
    b = _run(tmp_path, 1, {"settle-mdn8nearest8-prim-tol": [1, 0, 0, 0], "sample-ibc": [0, 0, 0, 0]}, probs, **task)
    later = [_run(tmp_path, s, {"sample-ibc": v}, probs, folder=f"ibc{s}", methods={"sample-ibc": {"samples": 9}},
                  **task) for s, v in ((1, [1, 1, 1, 0]), (0, [0, 0, 1, 1]))]
    agg = aggregate_panda([load(a), load(b)], ["a", "b"], [a, b], added=[(load(d), d, "dfo") for d in later])
    assert agg["methods"]["sample-ibc@dfo"]["strict"] == [2, 3]            # seed 0's from ibc0, seed 1's from ibc1
    assert agg["methods"]["sample-ibc"]["strict"] == [0, 0]               # the seed runs' own row is kept
    assert [(x["wins"], x["losses"]) for x in agg["mcnemar"]["sample-ibc@dfo"]] == [(2, 2), (0, 2)]
    assert agg["labels"]["sample-ibc@dfo"] == "sample-ibc [dfo]"
    # an added row may be the headline the others are paired with, read from its own run's paths
    agg = aggregate_panda([load(a), load(b)], ["a", "b"], [a, b], headline="sample-ibc@dfo",
                          added=[(load(d), d, "dfo") for d in later])
    assert [(x["wins"], x["losses"]) for x in agg["mcnemar"]["settle-mdn8nearest8-prim-tol"]] == [(2, 2), (2, 0)]
    other = _run(tmp_path, 0, {"sample-ibc": [1, 1, 1, 1]}, probs, folder="other", task={"waypoints": 8},
                 split="test")
    with pytest.raises(ConfigError, match="task.waypoints"):
        aggregate_panda([load(a), load(b)], ["a", "b"], [a, b], added=[(load(other), other, "x")])
    stray = _run(tmp_path, 7, {"sample-ibc": [1, 1, 1, 1]}, probs, **task)
    with pytest.raises(ConfigError, match="seeds"):
        aggregate_panda([load(a), load(b)], ["a", "b"], [a, b], added=[(load(stray), stray, "x")])
    with pytest.raises(ConfigError, match="already has"):
        aggregate_panda([load(a), load(b)], ["a", "b"], [a, b], added=[(load(later[1]), later[1], "t")] * 2)
    r = run_script("eval/aggregate.py", a, b, "--add", f"dfo={later[0]}", "--add", f"dfo={later[1]}",
                   "--out", tmp_path / "agg")
    assert r.returncode == 0, r.stderr
    assert "sample-ibc [dfo]" in (tmp_path / "agg" / "aggregate.md").read_text()
    r = run_script("eval/aggregate.py", a, "--add", later[0])
    assert r.returncode == 2 and "TAG=RUN_DIR" in r.stderr


def test_runs_that_ran_other_rows_pool_the_rows_they_share(tmp_path):
    """Which rows and phases a run ran (run, reference, phases) changes no row: such runs pool the rows every run
    has, and a row that some seeds lack is listed with the seeds that ran it, never averaged over fewer seeds."""
    probs = [f"box/{i:04d}" for i in range(4)]
    a = _run(tmp_path, 0, {"settle-mdn8nearest8-prim-tol": [1, 1, 0, 0], "sample-ibc": [0, 0, 0, 1]}, probs,
             reference=True, phases=["alignment"])
    b = _run(tmp_path, 1, {"settle-mdn8nearest8-prim-tol": [1, 0, 0, 0]}, probs, reference=False, phases=[])
    agg = aggregate_panda([load(a), load(b)], ["a", "b"], [a, b])
    assert list(agg["methods"]) == ["settle-mdn8nearest8-prim-tol"]
    assert agg["methods"]["settle-mdn8nearest8-prim-tol"]["strict"] == [2, 1]
    assert agg["partial"] == {"sample-ibc": [0]}
    r = run_script("eval/aggregate.py", a, b, "--out", tmp_path / "agg")
    assert r.returncode == 0, r.stderr
    assert "sample-ibc (seeds 0)" in (tmp_path / "agg" / "aggregate.md").read_text()
    c = _run(tmp_path, 2, {"settle-mdn8nearest8-prim-tol": [1, 0, 0, 0]}, probs, folder="c", reference=False, phases=[],
             select=["energy"])
    with pytest.raises(ConfigError, match="select"):
        aggregate_panda([load(a), load(c)], ["a", "c"], [a, c])


def test_the_runs_of_one_seed_merge_and_a_row_counts_once(tmp_path):
    """A seed's rows may come from two runs under one config (a row run later): they merge under the rows' own names,
    the McNemar pairs read each row's own paths, and a row in two runs of a seed is refused."""
    probs = [f"box/{i:04d}" for i in range(4)]
    a = _run(tmp_path, 0, {"settle-mdn8nearest8-prim-tol": [1, 1, 0, 0], "sample-ibc": [0, 0, 0, 1]}, probs)
    b = _run(tmp_path, 1, {"settle-mdn8nearest8-prim-tol": [1, 0, 0, 0]}, probs)
    b2 = _run(tmp_path, 1, {"sample-ibc": [0, 1, 1, 0]}, probs, folder="s1_ibc")
    agg = aggregate_panda([load(a), load(b), load(b2)], ["a", "b", "b2"], [a, b, b2])
    assert agg["seeds"] == [0, 1] and agg["runs"] == ["a", "b + b2"] and agg["partial"] == {}
    assert agg["methods"]["sample-ibc"]["strict"] == [1, 2]
    assert [(x["wins"], x["losses"]) for x in agg["mcnemar"]["sample-ibc"]] == [(2, 1), (1, 2)]
    with pytest.raises(ConfigError, match="in two runs"):
        aggregate_panda([load(a), load(b), load(b)], ["a", "b", "b again"], [a, b, b])
