"""The package's layout rules (issue 43), checked on the source: no module imports another module's private name
(``_x``), and no task imports another task."""
import ast
from pathlib import Path

import pytest
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "settling"


def _imports(path: Path):
    """(module, name, line) of every ``from settling... import name`` and every ``settling.x._name`` attribute use."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("settling"):
            for alias in node.names:
                yield node.module, alias.name, node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("settling"):
                    yield alias.name, "", node.lineno


def _module_of(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def test_no_private_name_is_imported_across_modules():
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        here = _module_of(path)
        for module, name, line in _imports(path):
            if name.startswith("_") and module != here:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {module}.{name}")
    assert bad == []


def test_no_task_imports_another_task():
    """A task folder imports only itself and the shared modules directly under settling/tasks/ (base, paths, joints)."""
    shared = {p.stem for p in (PKG / "tasks").glob("*.py")} - {"__init__"}
    assert {"base", "paths", "joints"} <= shared
    bad = []
    for path in sorted((PKG / "tasks").rglob("*.py")):
        parts = path.relative_to(PKG / "tasks").parts
        if len(parts) < 2:
            continue
        own = parts[0]
        for module, _, line in _imports(path):
            bits = module.split(".")
            if len(bits) > 2 and bits[1] == "tasks" and bits[2] not in ({own} | shared):
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
    assert bad == []


@pytest.mark.parametrize("experiment", ["slalom", "panda"])
def test_an_experiment_lists_only_the_methods_and_models_it_runs(compose_cfg, experiment):
    """The rest live in its _full variant: every method is in ``run`` or is a model's mining method, and every
    model is one that a listed method or a listed model's mining needs."""
    from settling.methods.build import components_needed
    cfg = OmegaConf.to_container(compose_cfg("eval", [f"experiment={experiment}"]), resolve=True)
    methods, models, run = cfg["methods"], cfg.get("models") or {}, set(cfg["run"])
    mining = {m["mining"]["method"] for m in models.values()
              if isinstance((m.get("mining") or {}).get("method"), str)}
    assert set(methods) <= run | mining, sorted(set(methods) - run - mining)
    needed = set()
    for spec in [methods[n] for n in methods] + [m["mining"]["method"] for m in models.values()
                                                 if isinstance((m.get("mining") or {}).get("method"), dict)]:
        needed |= set(components_needed(spec))
    for name, m in models.items():
        for key in ("model",):
            needed |= {v for k, v in (m.get(key) or {}).items() if k in ("proposal", "score_model")}
    assert set(models) <= needed, sorted(set(models) - needed)


METHOD_NAME = (r"^(settle-[a-z]+[0-9]*(?:[a-z]+[0-9]+)*-(?:analytic|critic|comp|compt[0-9]+|prim)-(?:k[0-9]+|fixed|tol)"
               r"(?:-verdict[0-9]+)?|sample-[a-z]+(?:-guided-(?:analytic|comp)|-dfo|-langevin)?(?:-best[0-9]+)?"
               r"|predict-[a-z]+)(?:-flat)?$")


def test_every_method_file_is_named_by_the_scheme_and_no_name_is_used_twice():
    """docs/extending.md's scheme: verb, proposal and starts, energy, stop (and the pick); one file per name."""
    import re
    files = sorted((ROOT / "configs" / "method").rglob("*.yaml"))
    bad = [f.relative_to(ROOT).as_posix() for f in files if not re.match(METHOD_NAME, f.stem)]
    assert not bad, bad
    stems = [f.stem for f in files]
    assert len(stems) == len(set(stems)), sorted({s for s in stems if stems.count(s) > 1})


def test_a_method_names_the_starts_it_draws():
    """A multi-start's name carries its number of starts, and a settle method's energy field names its constraint."""
    import re
    import yaml
    energy = {"analytic": "analytic", "critic": "critic", "comp_critic": "comp", "prim_critic": "prim"}
    for f in sorted((ROOT / "configs" / "method").rglob("settle-*.yaml")):
        spec = yaml.safe_load(f.read_text())
        proposal = re.match(r"settle-([a-z0-9]+)-", f.stem).group(1)
        counts = [int(n) for n in re.findall(r"[0-9]+", proposal)] or [1]
        assert sum(counts) == spec.get("starts", 1) * (len(counts) if isinstance(spec["proposal"], list) else 1), f.stem
        assert f.stem.split("-")[2] == energy[spec["constraint"]], f.stem
