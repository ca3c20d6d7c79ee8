"""Small helpers the tests share (imported as ``helpers``: pytest puts tests/ on the path)."""
import contextlib
import io
import runpy
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from settling.cli import preflight, register_configs
from settling.config import CONFIG_DIR

ROOT = Path(__file__).resolve().parents[1]


def compose(name: str, overrides=()):
    """The config ``name`` with ``overrides``, by Hydra's compose API (usable in module-scoped
    fixtures, where conftest's function-scoped ``compose_cfg`` is not)."""
    register_configs()
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
            return hydra_compose(config_name=name, overrides=list(overrides))
    finally:
        GlobalHydra.instance().clear()


def required_overrides(experiment: str, folder) -> list:
    """What an experiment config needs besides its file: the analyses that read a run's returned paths get a
    source run under ``folder`` holding one good ``paths/predict-mse.pt`` (they check it when the config builds);
    ``panda_select`` a row with its saved candidates, and a models folder holding the score model's checkpoint
    (only its presence is checked then)."""
    if experiment not in ("panda_modes", "panda_refine", "panda_select"):
        return []
    (folder / "paths").mkdir(parents=True, exist_ok=True)
    paths = {"problem": ["box/0001"], "waypoints": torch.zeros(1, 16, 7, dtype=torch.float64),
             "valid": torch.tensor([True])}
    if experiment != "panda_select":
        torch.save(paths, folder / "paths" / "predict-mse.pt")
        return [f"source={folder}"]
    torch.save({**paths, "candidate_states": torch.zeros(1, 2, 98, dtype=torch.float64),
                "candidate_valid": torch.ones(1, 2, dtype=torch.bool), "candidate_grade": torch.zeros(1, 2)},
               folder / "paths" / "settle-mdn8nearest8-prim-tol.pt")
    (folder / "models" / "prim_critic" / "checkpoints").mkdir(parents=True, exist_ok=True)
    (folder / "models" / "prim_critic" / "checkpoints" / "last.pt").touch()
    return [f"source={folder}", f"models_dir={folder / 'models'}"]


def tensors_equal(a, b) -> bool:
    """Every tensor of two nested state containers is bit-identical (and the structure matches)."""
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(tensors_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(tensors_equal(x, y) for x, y in zip(a, b))
    return a == b


def preflight_error(capsys, config_name: str, *argv) -> subprocess.CompletedProcess:
    """What an entry point's check of its command line (``settling.cli.preflight``, the first thing each script
    runs) does with ``argv``, in this process: its exit status and what it printed, as a CompletedProcess. A few
    tests per script run the real process; the many bad-input cases are checked here, without a Python start each."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        preflight(CONFIG_DIR, config_name, list(argv))
    out = capsys.readouterr()
    return subprocess.CompletedProcess([config_name, *argv], exit_.value.code, out.out, out.err)


def one_error_line(r: subprocess.CompletedProcess, *needles, code=None) -> str:
    """The command failed (with status ``code``, if given) and wrote exactly one non-empty stderr line,
    'error: ...', containing every needle; that line."""
    assert r.returncode != 0, r.stdout[-2000:]
    if code is not None:
        assert r.returncode == code, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error:"), lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def run_script(script: str, *args) -> subprocess.CompletedProcess:
    """``python <script> <args>`` for a plain (non-Hydra) entry point of ``eval/``, run in this process as its
    ``__main__`` with that argv: its exit status and what it printed, as a CompletedProcess."""
    out, err, code = io.StringIO(), io.StringIO(), 0
    argv = [str(ROOT / script), *map(str, args)]
    saved = sys.argv
    try:
        sys.argv = argv
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            runpy.run_path(argv[0], run_name="__main__")
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else 1)
        if not isinstance(exit_.code, (int, type(None))):
            err.write(f"{exit_.code}\n")
    finally:
        sys.argv = saved
    return subprocess.CompletedProcess(argv, code, out.getvalue(), err.getvalue())
