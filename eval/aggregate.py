"""Aggregate learned runs over training seeds: ``python eval/aggregate.py RUN_DIR [RUN_DIR ...]``.

Each RUN_DIR is an ``experiment=learned`` run directory (it holds metrics.json). Runs are pooled
only when they were evaluated under the same config, of distinct checkpoints trained under the same
config except the seed (``settling.reporting.aggregate``); otherwise one ``error:`` line names what differs.
Writes ``aggregate.json`` and ``aggregate.md`` into ``--out`` (default: the first run's parent).
"""
import argparse
import json
from pathlib import Path

from settling.reporting.aggregate import aggregate, summary_lines
from settling.cli import fail, guard
from settling.io import write_json


def load_metrics(d: Path, experiment: str) -> dict:
    """The metrics.json of run directory ``d`` (or ``d`` itself if it is the file), or one error line."""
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
    return m


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="experiment=learned run directories")
    ap.add_argument("--paper", type=Path, default=None, help="an experiment=paper run directory (analytic rows)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    runs = [load_metrics(d, "learned") for d in args.runs]
    paper = load_metrics(args.paper, "paper") if args.paper else None
    agg = aggregate(runs, names=[str(d) for d in args.runs])
    text = "\n".join(summary_lines(paper, agg))
    out = args.out or args.runs[0].parent
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "aggregate.json", agg)
    (out / "aggregate.md").write_text(text + "\n")
    print(text)
    return agg


if __name__ == "__main__":
    guard(main)
