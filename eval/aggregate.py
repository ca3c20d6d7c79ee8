"""Aggregate learned runs over training seeds: ``python eval/aggregate.py RUN_DIR [RUN_DIR ...]``.

Each RUN_DIR is an ``experiment=learned`` run directory (it holds metrics.json). Writes
``aggregate.json`` and ``aggregate.md`` into ``--out`` (default: the first run's parent).
"""
import argparse
import json
from pathlib import Path

from settling.experiments.learned import aggregate, summary_lines
from settling.harness import write_json


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="experiment=learned run directories")
    ap.add_argument("--paper", type=Path, default=None, help="an experiment=paper run directory (analytic rows)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    runs = []
    for d in args.runs:
        f = d / "metrics.json"
        if not f.exists():
            ap.error(f"{f} does not exist (is {d} an experiment=learned run directory?)")
        m = json.loads(f.read_text())
        if m.get("experiment") != "learned":
            ap.error(f"{f} is from experiment={m.get('experiment')}, not learned")
        runs.append(m)
    paper = json.loads((args.paper / "metrics.json").read_text()) if args.paper else None
    agg = aggregate(runs)
    out = args.out or args.runs[0].parent
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "aggregate.json", agg)
    text = "\n".join(summary_lines(paper, agg))
    (out / "aggregate.md").write_text(text + "\n")
    print(text)
    return agg


if __name__ == "__main__":
    main()
