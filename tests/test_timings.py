"""eval/timings.py builds the time table from the runs' own metrics.json: every timed phase, every model
trained (not the reused ones), the total, and when and under what load each run was measured."""
import json
from pathlib import Path

from helpers import run_script


def _metrics(d: Path, experiment: str, total: float, training=None, **phases):
    d.mkdir(parents=True)
    (d / "metrics.json").write_text(json.dumps({
        "experiment": experiment, "timing": {**phases, "total_s": total}, "training": training or {},
        "config": {"threads": 1},
        "run": {"torch": "2.13.0+cpu", "timing": {"date": "2026-12-15T08:00:00", "load_avg_start": 0.4,
                                                     "load_avg_end": 0.9}}}))


def _run(*args):
    return run_script("eval/timings.py", *args)


def test_the_table_comes_from_the_runs(tmp_path):
    main = tmp_path / "main"
    _metrics(main / "paper", "paper", 12.25, table_s=2.5, sweep_s=3.0)
    _metrics(main / "learned_s0", "learned", 40.0, training={
        "mse": {"steps": 1500, "timing": {"train_s": 5.04}},
        "critic": {"steps": 1500, "reused": True, "timing": {"train_s": 99.0}}})
    (main / "summary.json").write_text(json.dumps({"timing": {"wall_s": 55.5}}))
    r = _run(main, "--out", tmp_path / "t.md")
    assert r.returncode == 0, r.stderr
    rows = r.stdout.splitlines()
    assert "| `paper` (paper) | table | 2.5 | 2026-12-15T08:00:00 | 0.4 -> 0.9 | 1 | 2.13.0+cpu |" in rows
    assert "| `paper` (paper) | **total** | **12.2** |" in r.stdout                    # 12.25 rounds to 12.2
    assert "| `learned_s0` (learned) | train mse (1500 steps) | 5.0 |" in r.stdout
    assert "train critic" not in r.stdout                                            # reused: it did not train here
    assert "| `main` (main job) | **wall, everything** | **55.5** |" in r.stdout
    assert (tmp_path / "t.md").read_text() == r.stdout
    short = _run(main, "--totals").stdout.splitlines()
    assert len(short) == 2 + 3 and all("total" in r or "wall" in r for r in short[2:])   # header, 2 totals, wall


def test_a_load_triple_shows_its_one_minute_value(tmp_path):
    _metrics(tmp_path / "r", "paper", 1.0)
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    m["run"]["timing"].update(load_avg_start=[1.25, 0.5, 0.1], load_avg_end=[2.0, 1.0, 0.5])
    m["config"]["threads"] = None
    (tmp_path / "r" / "metrics.json").write_text(json.dumps(m))
    assert "| 1.25 -> 2 | torch default |" in _run(tmp_path / "r").stdout


def test_a_folder_without_runs_is_one_line(tmp_path):
    r = _run(tmp_path)
    assert r.returncode != 0 and "holds no metrics.json" in r.stderr and "Traceback" not in r.stderr
