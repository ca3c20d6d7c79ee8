"""Config discoverability: every key of every experiment's schema has a one-line description that --help
prints, the help of an experiment lists only its own keys (with its models' and methods' keys), and an
unknown key suggests the real one."""
import dataclasses
import typing
from pathlib import Path

from helpers import one_error_line, preflight_error

from settling.cli import help_text
from settling.experiments.evaluator import experiment_class
from settling.config import field_comments

ROOT = Path(__file__).resolve().parents[1]


def _schemas():
    from omegaconf import OmegaConf
    for path in [*sorted((ROOT / "configs" / "experiment").glob("*.yaml")), ROOT / "configs" / "train.yaml"]:
        target = OmegaConf.load(path).get("_target_")
        if target:
            cls = experiment_class({"_target_": target})
            yield cls.name, cls.Config


def _undescribed(cls, seen):
    if cls in seen:
        return []
    seen.add(cls)
    notes, hints, out = field_comments(cls), typing.get_type_hints(cls), []
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        inner = [t, *typing.get_args(t)]
        nested = [a for a in inner if dataclasses.is_dataclass(a)]
        for a in nested:
            out += _undescribed(a, seen)
        if not nested and f.name not in notes:
            out.append(f"{cls.__name__}.{f.name}")
    return out


def test_every_config_field_has_a_description():
    seen, missing = set(), []
    for _, schema in _schemas():
        missing += _undescribed(schema, seen)
    assert not missing, missing


def test_help_lists_the_experiments_own_keys_with_descriptions(compose_cfg):
    slalom = help_text(compose_cfg("eval", ["experiment=slalom"]))
    assert "models.mdn_set.model.components = 8    # mixture components" in slalom
    assert "methods.settle-ddpm16-comp-k12.starts = 16" in slalom
    assert "contexts.jitter" not in slalom and "sweep.jitters" not in slalom      # the paper task's keys
    paper = help_text(compose_cfg("eval", ["experiment=paper"]))
    assert "operator.lr = 0.025    # step size" in paper and "models." not in paper


def test_unknown_key_suggests_the_real_one(capsys):
    r = preflight_error(capsys, "train", "model=mlp_critic", "hidden=64")               # train/train.py's check
    one_error_line(r, "did you mean 'model.hidden'?", code=2)


def test_the_learned_grid_names_its_methods_by_their_config_labels():
    """One label per method: the grid's MSE rows are the methods of configs/method/ and carry their labels."""
    import yaml
    from settling.tasks.geometric.learned_report import GRID_LABELS
    method_dir = Path(__file__).resolve().parents[1] / "configs" / "method"
    for key, name in (("mlp.none", "predict-mse-flat"), ("mlp.analytic", "settle-mse-analytic-fixed-flat"),
                      ("mlp.critic", "settle-mse-critic-fixed-flat")):
        assert GRID_LABELS[key] == yaml.safe_load((method_dir / f"{name}.yaml").read_text())["label"]
    assert len(set(GRID_LABELS.values())) == len(GRID_LABELS)
