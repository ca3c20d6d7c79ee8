"""Two runs writing one directory at once (issue 44): the second is refused in one line, before any work; and what a
killed run leaves (a cache builder's temp file) is cleaned up by the next."""
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from settling import cache as data_cache
from settling.errors import ConfigError
from settling.io import DirectoryLock, save_tensors

ROOT = Path(__file__).resolve().parents[1]


def test_a_second_run_into_a_run_directory_in_use_is_refused(tmp_path):
    run = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from settling.io import DirectoryLock\n"
                               f"with DirectoryLock({str(run)!r}, 'busy'):\n    print('held', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        r = subprocess.run([sys.executable, "eval/evaluate.py", "experiment=paper", f"hydra.run.dir={run}"],
                           cwd=ROOT, capture_output=True, text=True, timeout=300)
        lines = [line for line in r.stderr.splitlines() if line.strip()]
        assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
        assert f"pid {holder.pid}" in lines[-1] and "hydra.run.dir" in lines[-1]
        assert not (run / "metrics.json").exists()
    finally:
        holder.kill()
        holder.wait()
    with DirectoryLock(run, "busy", ConfigError):             # the killed holder's lock went with it
        with pytest.raises(ConfigError, match=f"pid {os.getpid()}"):
            with DirectoryLock(run, "held by pid {pid}", ConfigError):
                pass


def test_stale_temp_files_of_a_killed_builder_are_removed(tmp_path):
    path = tmp_path / "set.pt"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".set.pt.{int(dead.stdout)}.abcd1234.tmp"
    live = tmp_path / f".set.pt.{os.getpid()}.abcd1234.tmp"            # a builder still running: kept
    stale.write_bytes(b"")
    live.write_bytes(b"")
    data = data_cache.cached(path, {"kind": "t"}, lambda: {"x": torch.ones(2)})
    assert torch.equal(data["x"], torch.ones(2)) and not stale.exists() and live.exists()


def test_save_tensors_leaves_no_half_file(tmp_path, monkeypatch):
    path = save_tensors({"a": torch.zeros(3)}, tmp_path / "p.pt")
    assert torch.load(path, weights_only=True)["a"].shape == (3,)

    def broken(obj, f, *a, **k):
        Path(f).write_bytes(b"half")
        raise OSError("disk full")
    monkeypatch.setattr(torch, "save", broken)
    with pytest.raises(OSError):
        save_tensors({"a": torch.ones(3)}, path)
    assert torch.load(path, weights_only=True)["a"].sum() == 0 and sorted(p.name for p in tmp_path.iterdir()) == ["p.pt"]
