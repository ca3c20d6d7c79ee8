"""Aggregate runs over training seeds: ``python eval/aggregate.py RUN_DIR [RUN_DIR ...]``.

Each RUN_DIR is an ``experiment=learned`` or an ``experiment=panda`` run directory (it holds metrics.json; a Panda
run also its ``paths/``), all of one experiment. Panda runs: each method's strict and verified success per seed and
the mean, a paired exact McNemar test per seed between the headline row and each other row, the strict success per
family, the verdicts the finer judge changes and the recorded seconds per problem
(``settling.tasks.panda.aggregate``). Several runs of one seed under one config (a row run later) merge, each row
counted once; ``--add TAG=RUN_DIR`` joins a later run's rows under another config (on the same split and task) to
the run of its training seed, as ``<row>@TAG``. Learned runs are pooled
only when they were evaluated under the same config, of distinct checkpoints trained under the same
config except the seed (``settling.reporting.aggregate``); otherwise one ``error:`` line names what differs.
Writes ``aggregate.json`` and ``aggregate.md`` into ``--out`` (default: the first run's parent), and for Panda runs
``per_family.png``: each row's strict success per family, the mean over the seeds.
"""
import argparse
import json
import sys
from pathlib import Path

from settling.tasks.panda import aggregate as panda_aggregate
from settling.reporting.aggregate import aggregate, summary_lines
from settling.cli import fail, guard
from settling.io import write_json


def load_metrics(d: Path, experiment: str) -> dict:
    """The metrics.json of run directory ``d`` (or ``d`` itself if it is the file), or one error line. A Panda run
    that stopped before its end (its provisional metrics.json: the config, no ``run`` record) gives the rows it
    finished, each final when written, and a warning; any other unfinished run is refused."""
    f = d if d.is_file() else d / "metrics.json"
    if not f.exists():
        fail(f"{f} does not exist (is {d} an experiment={experiment} run directory?)")
    try:
        m = json.loads(f.read_text())
    except json.JSONDecodeError as err:
        fail(f"{f} is not valid JSON ({err.msg} at line {err.lineno}, column {err.colno}); it may be truncated: "
             f"rerun that evaluation")
    except (OSError, UnicodeDecodeError) as err:
        fail(f"cannot read {f}: {getattr(err, 'strerror', None) or err}")
    if not isinstance(m, dict):
        fail(f"{f} holds a JSON {type(m).__name__}, not an evaluation's metrics")
    if m.get("experiment") != experiment:
        fail(f"{f} is from experiment={m.get('experiment')}, not {experiment}")
    if "config" not in m:
        fail(f"{f} has no config: it is the provisional metrics.json of a run that stopped (written before runs "
             f"recorded their config); rerun it")
    if "run" not in m:
        if experiment != "panda":
            fail(f"{f} is the provisional metrics.json of a run that did not finish; rerun it")
        print(f"warning: {f} is from a run that did not finish: only the rows it finished are pooled",
              file=sys.stderr)
    return m


def write(out: Path, agg: dict, lines: list) -> dict:
    """aggregate.json and aggregate.md into ``out``; the table printed."""
    text = "\n".join(lines)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "aggregate.json", agg)
    (out / "aggregate.md").write_text(text + "\n")
    print(text)
    return agg


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="experiment=learned (or experiment=panda) run directories")
    ap.add_argument("--paper", type=Path, default=None, help="an experiment=paper run directory (analytic rows)")
    ap.add_argument("--headline", default=panda_aggregate.HEADLINE, help="Panda: the row the McNemar tests pair")
    ap.add_argument("--add", action="append", default=[], metavar="TAG=RUN_DIR",
                    help="Panda: a run whose rows join the run of its training seed, as <row>@TAG (repeatable)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    first = args.runs[0] if args.runs[0].is_file() else args.runs[0] / "metrics.json"
    try:
        kind = json.loads(first.read_text()).get("experiment") if first.exists() else "learned"
    except (ValueError, OSError, AttributeError):
        kind = "learned"                 # load_metrics names the problem
    if kind == "panda":
        runs = [load_metrics(d, "panda") for d in args.runs]
        added = []
        for spec in args.add:
            tag, sep, d = spec.partition("=")
            if not (sep and tag and d):
                fail(f"--add takes TAG=RUN_DIR, got {spec!r}")
            added.append((load_metrics(Path(d), "panda"), Path(d), tag))
        agg = panda_aggregate.aggregate_panda(runs, [str(d) for d in args.runs], args.runs, args.headline, added)
        out = args.out or args.runs[0].parent
        write(out, agg, panda_aggregate.summary_lines(agg, agg["labels"]))
        if agg["methods"]:
            from settling.tasks.panda.plots import success_per_family     # matplotlib, only for Panda runs
            fig = success_per_family(panda_aggregate.as_metrics(agg), agg["labels"], title="Strict success per family, "
                                     f"the mean over training seeds {', '.join(map(str, agg['seeds']))}")
            fig.savefig(out / "per_family.png", dpi=120, bbox_inches="tight")
        return agg
    runs = [load_metrics(d, "learned") for d in args.runs]
    paper = load_metrics(args.paper, "paper") if args.paper else None
    agg = aggregate(runs, names=[str(d) for d in args.runs])
    return write(args.out or args.runs[0].parent, agg, summary_lines(paper, agg))


if __name__ == "__main__":
    guard(main)
