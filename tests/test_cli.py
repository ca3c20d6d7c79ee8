"""The command line: bad input gives one line naming the problem and a non-zero exit."""
import subprocess
import sys
from pathlib import Path

import pytest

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
def test_bad_config_gives_one_line_error(arg, needle):
    r = run_eval(arg)
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error:") and needle in lines[0]


def test_every_experiment_config_composes(compose_cfg):
    for path in sorted((ROOT / "configs" / "experiment").glob("*.yaml")):
        cfg = compose_cfg("eval", [f"experiment={path.stem}"])
        assert cfg.runner is not None and cfg.name
