"""Aggregate ``experiment=panda`` runs over training seeds: each method's strict and verified success per seed and
their mean, and a paired exact McNemar test, per seed, between the headline row and every other row.

Runs are pooled only when they were evaluated under the same config except the training seed (and the keys that
change no result, ``aggregate.EVAL_IGNORED``), on the same problems, each seed once; otherwise one ``ConfigError``
names what differs. The paired verdicts come from each run's ``paths/<method>.pt`` (``valid``, in the order of
``problem``), read as data.
"""
from __future__ import annotations

from pathlib import Path

import torch

from settling.errors import ConfigError
from settling.reporting.aggregate import check_same_config
from settling.stats import mcnemar_exact
from settling.tasks.panda.runs import read_paths

HEADLINE = "settle-mdn16-prim-tol"


def load_verdicts(run_dir: Path, method: str, problems: list) -> torch.Tensor:
    """(B,) bool: the judge's verdict on each strict path of ``method`` in ``run_dir``, in ``problems``' order."""
    saved = read_paths(Path(run_dir) / "paths" / f"{method}.pt")
    if list(saved["problem"]) != list(problems):
        raise ConfigError(f"{Path(run_dir) / 'paths' / f'{method}.pt'} is over other problems than the first run's: "
                          f"the runs cannot be paired")
    return saved["valid"]


def aggregate_panda(runs: list[dict], names: list[str], run_dirs: list[Path], headline: str = HEADLINE) -> dict:
    """{'seeds', 'methods': {name: {'strict': [per seed], 'verified': [...], 'strict_mean', 'verified_mean', 'n'}},
    'mcnemar': {peer: [per seed {'wins', 'losses', 'p'}]}}: ``wins`` the problems the headline solves and the peer
    does not."""
    if not runs:
        raise ConfigError("no panda runs to aggregate")
    for r, name in zip(runs, names):
        if r.get("experiment") != "panda":
            raise ConfigError(f"{name} is from experiment={r.get('experiment')}, not panda")
    check_same_config(runs, names)
    seeds = [r["config"]["train_seed"] for r in runs]
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"cannot aggregate: training seeds {seeds} repeat; each seed may be counted once")
    methods = [m for m in runs[0]["overall"] if all(m in r["overall"] for r in runs)]
    out = {"seeds": seeds, "runs": names, "headline": headline, "methods": {}, "mcnemar": {}}
    for m in methods:
        strict = [int(r["overall"][m]["valid"]) for r in runs]
        verified = [int(r["overall"][m].get("verified", {"valid": r["overall"][m]["valid"]})["valid"]) for r in runs]
        n = runs[0]["overall"][m]["n"]
        out["methods"][m] = {"n": n, "strict": strict, "verified": verified,
                             "strict_mean": sum(strict) / len(strict), "verified_mean": sum(verified) / len(verified)}
    if headline in methods:
        problems = [read_paths(Path(d) / "paths" / f"{headline}.pt")["problem"] for d in run_dirs]
        for m in methods:
            if m in (headline, "reference"):
                continue
            out["mcnemar"][m] = []
            for d, probs in zip(run_dirs, problems):
                a, b = load_verdicts(d, headline, probs), load_verdicts(d, m, probs)
                wins, losses = int((a & ~b).sum()), int((~a & b).sum())
                out["mcnemar"][m].append({"wins": wins, "losses": losses, "p": mcnemar_exact(wins, losses)})
    return out


def summary_lines(agg: dict, labels: dict | None = None) -> list[str]:
    labels = labels or {}
    seeds = agg["seeds"]
    lines = [f"# Panda over training seeds {', '.join(map(str, seeds))}", "",
             "| Method | Strict per seed | Strict mean | Verified per seed | Verified mean | McNemar vs "
             f"{agg['headline']} per seed (wins/losses, p) |", "|---|---|---|---|---|---|"]
    for m, r in agg["methods"].items():
        mc = agg["mcnemar"].get(m)
        cell = "" if not mc else "; ".join(f"{x['wins']}/{x['losses']}, p = {x['p']:.2g}" for x in mc)
        lines.append(f"| {labels.get(m, m)} | {', '.join(map(str, r['strict']))} / {r['n']} | "
                     f"{r['strict_mean'] / r['n']:.3f} | {', '.join(map(str, r['verified']))} | "
                     f"{r['verified_mean'] / r['n']:.3f} | {cell} |")
    return lines
