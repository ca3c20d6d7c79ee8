"""Aggregate ``experiment=panda`` runs over training seeds: each method's strict and verified success per seed and
their mean, a paired exact McNemar test, per seed, between the headline row and every other row, each method's
strict success per family (from its paths' problem names), the verdicts that the finer judge (``fine_judge``)
changes and the seconds per problem each run recorded.

Runs are pooled only when they were evaluated under the same config except the training seed (and the keys that
change no result, ``aggregate.EVAL_IGNORED``, and ``ROW_CHOICE``: which rows and phases a run ran), on the same
problems; otherwise one ``ConfigError`` names what differs. A seed's rows may come from several runs
(``merge_seeds``): a row evaluated later under the same config joins its seed under its own name, and a row in two
runs of one seed is refused. A row is pooled where every seed has it; the others are listed (``partial``) with the
seeds that ran them. The paired verdicts come from each run's ``paths/<method>.pt`` (``valid``, in the order of
``problem``), read as data.
"""
from __future__ import annotations

from pathlib import Path

import torch

from settling.errors import ConfigError
from settling.reporting.aggregate import (EVAL_IGNORED, check_same_config, drop_keys, first_few,
                                          flatten_keys, key_differences)
from settling.stats import mcnemar_exact
from settling.tasks.panda.runs import read_paths

HEADLINE = "settle-mdn8nearest8-prim-tol"
# Which rows and phases a run ran. No row depends on them: each method draws from a stream named by the method,
# and each model is trained from its own config and the seed, whatever else runs beside it.
ROW_CHOICE = ("run", "reference", "phases")


def load_verdicts(source: dict, keys) -> dict:
    """{(run index, row): {'file', 'problem', 'valid'}}: each row's strict verdicts, read once from the paths file
    that ``source`` names for it (an added row's file has its own name)."""
    out = {}
    for key in keys:
        d, row = source[key]
        f = Path(d) / "paths" / f"{row}.pt"
        saved = read_paths(f)
        out[key] = {"file": f, "problem": list(saved["problem"]), "valid": saved["valid"]}
    return out


def paired(a: dict, b: dict) -> tuple[int, int]:
    """(wins, losses) of verdicts ``a`` against ``b`` over the same problems in the same order."""
    if b["problem"] != a["problem"]:
        raise ConfigError(f"{b['file']} is over other problems than its seed's run: the runs cannot be paired")
    return int((a["valid"] & ~b["valid"]).sum()), int((~a["valid"] & b["valid"]).sum())


def _split_and_task(config: dict) -> dict:
    return {k: v for k, v in drop_keys(flatten_keys(config), EVAL_IGNORED).items()
            if k == "split" or k.startswith("task.")}


def merge_seeds(runs: list[dict], names: list[str], run_dirs: list[Path]) -> tuple[list[dict], list[str], dict]:
    """One run per training seed: the runs of a seed under one config (each ran some of the rows, ``ROW_CHOICE``)
    merged, in the order the seeds first appear; a row in two runs of a seed is refused. Returns (runs, their names,
    {(run index, row): (run dir, the row's name in that run's paths)})."""
    merged, merged_names, source, seeds = [], [], {}, []
    for r, name, d in zip(runs, names, run_dirs):
        seed = r["config"]["train_seed"]
        if seed not in seeds:
            seeds.append(seed)
            merged.append({**r, "overall": {}, "labels": {}})
            merged_names.append(name)
        i = seeds.index(seed)
        if merged_names[i] != name:
            merged_names[i] += f" + {name}"
        for m, row in r["overall"].items():
            if (i, m) in source:
                raise ConfigError(f"cannot aggregate: seed {seed}'s row {m!r} is in two runs ({source[(i, m)][0]} and "
                                  f"{d}); the runs of a seed must not repeat a row")
            merged[i]["overall"][m] = row
            source[(i, m)] = (Path(d), m)
        merged[i]["labels"].update(r.get("labels", {}))
    return merged, merged_names, source


def add_rows(runs: list[dict], names: list[str], source: dict, added) -> list[dict]:
    """The runs with the rows of ``added`` ((metrics, run dir, tag) each) joined to the run of the same training seed,
    as ``<row>@<tag>`` (labelled ``<its label> [<tag>]``): rows evaluated later, beside a seed's run, on the same
    split and task. An added run's other keys (its methods' and models' configs, ``run``) may differ. ``source``
    ({(run index, row): (run dir, row)}) gains the added rows."""
    runs = [{**r, "overall": dict(r["overall"])} for r in runs]
    seeds = [r["config"]["train_seed"] for r in runs]
    for extra, d, tag in added:
        seed = extra.get("config", {}).get("train_seed")
        if extra.get("experiment") != "panda" or seed not in seeds:
            raise ConfigError(f"{d}: an added run must be a panda run of one of the seeds {seeds} "
                              f"(experiment={extra.get('experiment')}, train_seed={seed})")
        i = seeds.index(seed)
        diff = key_differences(_split_and_task(runs[i]["config"]), _split_and_task(extra["config"]))
        if diff:
            raise ConfigError(f"cannot add {d} to {names[i]}: another split or task ({first_few(diff)})")
        for m, row in extra["overall"].items():
            if m == "reference":
                continue
            name = f"{m}@{tag}"
            if name in runs[i]["overall"]:
                raise ConfigError(f"cannot add {d}: {names[i]} already has a row {name!r}")
            runs[i]["overall"][name] = row
            runs[i]["labels"] = {**runs[i].get("labels", {}), name: f"{extra.get('labels', {}).get(m, m)} [{tag}]"}
            source[(i, name)] = (Path(d), m)
    return runs


def aggregate_panda(runs: list[dict], names: list[str], run_dirs: list[Path], headline: str = HEADLINE,
                    added=()) -> dict:
    """{'seeds', 'methods': {name: {'strict': [per seed], 'verified': [...], 'strict_mean', 'verified_mean', 'n',
    'fine_changed': [...], 'seconds_per_problem': [...]}}, 'per_family' (``per_family_counts``), 'mcnemar': {peer:
    [per seed {'wins', 'losses', 'p'}]}}: ``wins`` the problems the headline solves and the peer does not.
    ``added``: runs whose rows join their seed's run (``add_rows``)."""
    if not runs:
        raise ConfigError("no panda runs to aggregate")
    for r, name in zip(runs, names):
        if r.get("experiment") != "panda":
            raise ConfigError(f"{name} is from experiment={r.get('experiment')}, not panda")
    check_same_config(runs, names, EVAL_IGNORED + ROW_CHOICE)
    runs, names, source = merge_seeds(runs, names, run_dirs)
    seeds = [r["config"]["train_seed"] for r in runs]
    runs = add_rows(runs, names, source, added)
    rows = list(dict.fromkeys(m for r in runs for m in r["overall"]))
    methods = [m for m in rows if all(m in r["overall"] for r in runs)]
    partial = {m: [s for s, r in zip(seeds, runs) if m in r["overall"]] for m in rows if m not in methods}
    labels = {k: v for r in reversed(runs) for k, v in r.get("labels", {}).items()}
    out = {"seeds": seeds, "runs": names, "added": [str(d) for _, d, _ in added], "headline": headline,
           "labels": labels, "methods": {}, "mcnemar": {}, "partial": partial}
    for m in methods:
        strict = [int(r["overall"][m]["valid"]) for r in runs]
        verified = [int(r["overall"][m].get("verified", {"valid": r["overall"][m]["valid"]})["valid"]) for r in runs]
        n = runs[0]["overall"][m]["n"]
        out["methods"][m] = {"n": n, "strict": strict, "verified": verified,
                             "strict_mean": sum(strict) / len(strict), "verified_mean": sum(verified) / len(verified),
                             "fine_changed": [fine_changed(r["overall"][m]) for r in runs],
                             "seconds_per_problem": [r["overall"][m].get("seconds_per_problem") for r in runs]}
    verdicts = load_verdicts(source, [(i, m) for m in methods for i in range(len(runs))])
    if methods:
        out["per_family"] = per_family_counts(methods, verdicts, len(runs))
    if headline in methods:
        for m in methods:
            if m in (headline, "reference"):
                continue
            out["mcnemar"][m] = []
            for i in range(len(runs)):
                wins, losses = paired(verdicts[(i, headline)], verdicts[(i, m)])
                out["mcnemar"][m].append({"wins": wins, "losses": losses, "p": mcnemar_exact(wins, losses)})
    return out


def fine_changed(row: dict):
    """How many of a row's strict verdicts the finer judge changes (either way), or None where it was not run."""
    fine = row.get("fine_judge")
    return None if not fine else int(fine["valid_to_invalid"]) + int(fine["invalid_to_valid"])


def per_family_counts(methods: list, verdicts: dict, n_runs: int) -> dict:
    """{family: {'n': problems, 'strict': {method: [valid per seed]}}}, each run's verdicts (``load_verdicts``)
    grouped by the family in its problems' names (``<family>/<index>``), so that added rows count the same way."""
    out = {}
    for m in methods:
        for i in range(n_runs):
            v = verdicts[(i, m)]
            families = [str(p).split("/")[0] for p in v["problem"]]
            for fam in dict.fromkeys(families):
                rows = torch.tensor([f == fam for f in families])
                entry = out.setdefault(fam, {"n": int(rows.sum()), "strict": {}})
                if int(rows.sum()) != entry["n"]:
                    raise ConfigError(f"{v['file']} has {int(rows.sum())} {fam} problems where another run has "
                                      f"{entry['n']}: the runs cannot be pooled per family")
                entry["strict"].setdefault(m, []).append(int(v["valid"][rows].sum()))
    for fam, entry in out.items():
        short = [m for m in methods if len(entry["strict"].get(m, [])) != n_runs]
        if short:
            raise ConfigError(f"the paths of {short[0]!r} lack the {fam} problems in some run: the runs cannot be "
                              f"pooled per family")
    return out


def as_metrics(agg: dict) -> dict:
    """The aggregate's means over the seeds in the shape of one run's metrics (``overall[m]['success']``,
    ``per_family[f][m]['success']``), so that a run's figures draw it."""
    fams = agg.get("per_family") or {}
    return {"overall": {m: {"success": r["strict_mean"] / r["n"]} for m, r in agg["methods"].items()},
            "per_family": {f: {m: {"success": sum(v) / len(v) / e["n"]} for m, v in e["strict"].items()}
                           for f, e in fams.items()}}


def _cells(values) -> str:
    return ", ".join("n/a" if v is None else (f"{v:.2f}" if isinstance(v, float) else str(v)) for v in values)


def summary_lines(agg: dict, labels: dict | None = None) -> list[str]:
    labels = labels or {}
    seeds = agg["seeds"]
    lines = [f"# Panda over training seeds {', '.join(map(str, seeds))}", "",
             "| Method | Strict per seed | Strict mean | Verified per seed | Verified mean | Changed at the finer "
             f"judge | s / problem (as recorded) | McNemar vs {agg['headline']} per seed (wins/losses, p) |",
             "|---|---|---|---|---|---|---|---|"]
    for m, r in agg["methods"].items():
        mc = agg["mcnemar"].get(m)
        cell = "" if not mc else "; ".join(f"{x['wins']}/{x['losses']}, p = {x['p']:.2g}" for x in mc)
        lines.append(f"| {labels.get(m, m)} | {', '.join(map(str, r['strict']))} / {r['n']} | "
                     f"{r['strict_mean'] / r['n']:.3f} | {', '.join(map(str, r['verified']))} | "
                     f"{r['verified_mean'] / r['n']:.3f} | {_cells(r.get('fine_changed', []))} | "
                     f"{_cells(r.get('seconds_per_problem', []))} | {cell} |")
    fams = agg.get("per_family") or {}
    if fams:
        lines += ["", "Strict per family, the mean over the seeds:", "",
                  "| Method | " + " | ".join(f"{f} ({e['n']})" for f, e in fams.items()) + " |",
                  "|---|" + "---|" * len(fams)]
        means = as_metrics(agg)["per_family"]
        for m in agg["methods"]:
            lines.append(f"| {labels.get(m, m)} | " + " | ".join(f"{means[f][m]['success']:.2f}" for f in fams) + " |")
    if agg.get("partial"):
        lines += ["", "Rows not run on every seed, left out above: " + "; ".join(
            f"{labels.get(m, m)} (seeds {', '.join(map(str, s))})" for m, s in agg["partial"].items()) + "."]
    return lines
