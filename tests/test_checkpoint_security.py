"""A checkpoint is data: loading one runs no code (issue 44).

Researchers share checkpoints, so a crafted one must be refused before anything is imported or called.
Each test builds the attack (a ``_target_`` naming a callable that writes a marker file, nested or not; a
pickled object whose unpickling writes one), loads it through every path a checkpoint comes in by
(``load_model``, ``models.<name>.checkpoint``, ``models_dir``, the CLI), and checks that the marker never
appears, beside a positive control: a checkpoint of today's format that holds only data still loads.
"""
import ast
import importlib
import os
import pickle
import pkgutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import settling
from settling.errors import CheckpointError
from settling.learning.checkpoints import FORMAT, load_model, read_checkpoint, save_checkpoint
from settling.learning.train import ModelSpec, load_or_train, reuse_record
from settling.models.base import Model
from settling.models.proposal import MLPProposal
from settling.models.registry import build_from_checkpoint_config, model_class, model_modules
from settling.tasks.geometric.task import GeometricTask

ROOT = Path(__file__).resolve().parents[1]
TASK = GeometricTask()
TINY = {"_target_": "settling.models.proposal.MLPProposal", **TASK.model_kwargs(), "hidden": 8}


def _good(path) -> Path:
    """A checkpoint of today's format, written by the package: the positive control."""
    torch.manual_seed(0)
    model = MLPProposal(**{k: v for k, v in TINY.items() if k != "_target_"})
    return save_checkpoint(path, model, TINY, {"seed": 0}, {"step": 1, "final": True})


def _crafted(path, model_cfg, state_dict=None, config=None) -> Path:
    """A data-only file in the checkpoint format whose model config is the attacker's."""
    payload = {"format": FORMAT, "model": model_cfg, "state_dict": state_dict or {}, "config": config or {"seed": 0},
               "meta": {"step": 1, "final": True}, "trainer": None}
    torch.save(payload, path)
    return path


class _Payload:
    """Unpickling this runs ``os.system`` (the classic pickle attack)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def _attacks(tmp_path):
    """{name: (checkpoint, marker)}: each would create its marker if it were built or unpickled."""
    out = {}
    src = tmp_path / "src.txt"
    src.write_text("x")

    def marker(name):
        return tmp_path / f"marker_{name}"

    out["os.system"] = (_crafted(tmp_path / "system.pt", {"_target_": "os.system", "_args_": [f"touch {marker('os.system')}"]}),
                        marker("os.system"))
    out["shutil.copyfile"] = (_crafted(tmp_path / "copy.pt", {"_target_": "shutil.copyfile", "src": str(src),
                                                              "dst": str(marker("shutil.copyfile"))}),
                              marker("shutil.copyfile"))
    # The package's own model class, with a torch.save nested in its arguments.
    nested = {**TINY, "hidden": {"_target_": "torch.save", "obj": 1, "f": str(marker("nested"))}}
    out["nested"] = (_crafted(tmp_path / "nested.pt", nested), marker("nested"))
    # A function of this package is not a model class either.
    out["package function"] = (_crafted(tmp_path / "fn.pt", {"_target_": "settling.io.write_json",
                                                             "path": str(marker("package function")), "data": {}}),
                               marker("package function"))
    pickled = tmp_path / "pickled.pt"
    payload = {"format": FORMAT, "model": TINY, "state_dict": {}, "config": {}, "meta": {"note": _Payload(marker("pickle"))}}
    torch.save(payload, pickled)
    out["pickle"] = (pickled, marker("pickle"))
    return out


def test_today_format_loads_and_crafted_checkpoints_run_no_code(tmp_path):
    model, payload = load_model(_good(tmp_path / "good.pt"), MLPProposal, space=TASK.space.spec())
    assert isinstance(model, MLPProposal) and payload["meta"]["step"] == 1                # the positive control
    for name, (path, marker) in _attacks(tmp_path).items():
        with pytest.raises(CheckpointError) as err:
            load_model(path, MLPProposal)
        msg = str(err.value)
        assert "\n" not in msg, name
        assert not marker.exists(), f"{name}: the crafted checkpoint ran code"
        if name == "pickle":
            assert "retrain it" in msg and "python train/train.py" in msg
            assert "posix.system" in msg or "os.system" in msg                        # names the object
        else:
            assert "not a model class of this package" in msg and "refused" in msg
    # The marker test has teeth: the same object, unpickled without the guard, does create its marker.
    marker = tmp_path / "marker_control"
    pickle.loads(pickle.dumps(_Payload(marker)))
    assert marker.exists()


def test_nothing_outside_the_package_is_imported(tmp_path, monkeypatch):
    """A target in a module the package does not own is refused before any import is attempted."""
    imported = []
    real = importlib.import_module
    monkeypatch.setattr(importlib, "import_module", lambda name, *a: imported.append(name) or real(name, *a))
    for target in ("os.system", "subprocess.run", "a_module_that_does_not_exist.f", "settling.io.write_json"):
        with pytest.raises(CheckpointError, match="not a model class of this package"):
            model_class(target, "ckpt")
    assert imported == []
    with pytest.raises(CheckpointError, match="_partial_"):
        build_from_checkpoint_config({**TINY, "_partial_": True}, "ckpt")


def test_every_model_class_of_the_package_is_in_the_registry():
    """A model class defined anywhere in the package (a task's own critic included) builds from a checkpoint."""
    found = set()
    for info in pkgutil.walk_packages(settling.__path__, "settling."):
        try:
            importlib.import_module(info.name)
        except ImportError:           # an optional extra that is not installed
            continue
    stack = [Model]
    while stack:
        cls = stack.pop()
        stack += cls.__subclasses__()
        if cls.__module__.startswith("settling."):
            found.add(f"{cls.__module__}.{cls.__qualname__}")
    assert "settling.models.proposal.MLPProposal" in found
    for target in sorted(found):
        assert model_class(target, "registry").__name__ == target.rsplit(".", 1)[1], target
    assert all(m.startswith("settling.") for m in model_modules())


def test_only_data_is_written(tmp_path):
    torch.manual_seed(0)
    model = MLPProposal(**{k: v for k, v in TINY.items() if k != "_target_"})
    path = tmp_path / "last.pt"
    with pytest.raises(CheckpointError, match=r"meta\.mean is a numpy\.ndarray"):
        save_checkpoint(path, model, TINY, {"seed": 0}, {"step": 1, "mean": np.zeros(3)})
    assert not path.exists() and list(tmp_path.iterdir()) == []                       # nothing half-written
    save_checkpoint(path, model, TINY, {"seed": 0}, {"step": 1, "shape": (2, 3)})
    assert read_checkpoint(path)["meta"]["shape"] == (2, 3)


def test_checkpoint_key_and_models_dir_refuse_crafted_files(tmp_path):
    spec = ModelSpec(model={k: v for k, v in TINY.items() if k not in TASK.model_kwargs()})
    attacks = _attacks(tmp_path)
    for name, (path, marker) in attacks.items():                       # models.<name>.checkpoint=<file>
        with pytest.raises(CheckpointError):
            load_or_train("proposal", ModelSpec(model=spec.model, checkpoint=str(path)), TASK, tmp_path / "m",
                          seed=0)
        assert not marker.exists(), name
    # models_dir=<dir>: a finished checkpoint whose record matches, so the model would be built from it.
    record = reuse_record(spec, TASK, 0, {**spec.model, **TASK.model_kwargs()})
    marker = tmp_path / "marker_models_dir"
    ckpt = tmp_path / "shared" / "proposal" / "checkpoints" / "last.pt"
    ckpt.parent.mkdir(parents=True)
    _crafted(ckpt, {"_target_": "shutil.copyfile", "src": str(attacks["os.system"][0]), "dst": str(marker)},
             config=record)
    with pytest.raises(CheckpointError, match="shutil.copyfile"):
        load_or_train("proposal", spec, TASK, tmp_path / "shared", seed=0)
    assert not marker.exists()


def test_the_cli_refuses_a_crafted_checkpoint_in_one_line(tmp_path):
    marker = tmp_path / "marker_cli"
    ckpt = _crafted(tmp_path / "critic.pt", {"_target_": "shutil.copyfile", "src": __file__, "dst": str(marker)})
    r = subprocess.run([sys.executable, "eval/evaluate.py", "experiment=learned", f"models.critic.checkpoint={ckpt}",
                        f"hydra.run.dir={tmp_path / 'run'}", f"task.data.cache_dir={tmp_path / 'cache'}",
                        "figures.enabled=false", "tensorboard=false", "samplers=[]"],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode != 0 and not marker.exists()
    err = [line for line in r.stderr.splitlines() if line.strip()]
    assert "Traceback" not in r.stderr and "shutil.copyfile" in err[-1] and "not a model class" in err[-1], r.stderr


def _torch_loads(tree: ast.AST):
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "load"
                and isinstance(node.func.value, ast.Name) and node.func.value.id == "torch"):
            yield node


def test_every_torch_load_passes_weights_only_true():
    """The package, the entry points and the tests: a bare torch.load is safe only on torch >= 2.6."""
    bare = []
    for folder in ("settling", "eval", "train", "tests"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            for call in _torch_loads(ast.parse(path.read_text())):
                kw = {k.arg: k.value for k in call.keywords}
                ok = isinstance(kw.get("weights_only"), ast.Constant) and kw["weights_only"].value is True
                if not ok:
                    bare.append(f"{path.relative_to(ROOT)}:{call.lineno}")
    assert bare == []
