"""The time table of one or more runs, generated from their metrics.json (never typed by hand).

    python eval/timings.py RUN_DIR [RUN_DIR ...] [--totals] [--out FILE]

Every metrics.json under each RUN_DIR (a main job's folder holds several) gives one row per phase it
timed, the seconds each model trained, and its total, with the date, the load average (1 min) at the
start and the end, the thread count and the torch build it ran with. The README's time table is this
script's output for the runs it names.
"""
import argparse
import json
import sys
from pathlib import Path

from settling.cli import guard
from settling.errors import ConfigError


def _one_minute(load) -> str:
    """The 1-minute load average, from a number or an os.getloadavg() triple."""
    if isinstance(load, (list, tuple)):
        load = load[0] if load else None
    return "?" if load is None else f"{load:g}"


def _rows(metrics_file: Path, root: Path) -> list[str]:
    try:
        m = json.loads(metrics_file.read_text())
    except ValueError as err:
        raise ConfigError(f"{metrics_file} is not readable JSON ({err})") from None
    run, timing = m.get("run") or {}, m.get("timing") or {}
    when = run.get("timing") or {}
    name = str(metrics_file.parent.relative_to(root)) if metrics_file.parent != root else root.name
    label = f"`{name}` ({m.get('experiment', '?')})"
    load = f"{_one_minute(when.get('load_avg_start'))} -> {_one_minute(when.get('load_avg_end'))}"
    threads = (m.get("config") or {}).get("threads")
    tail = f"{when.get('date', '?')} | {load} | {'torch default' if threads is None else threads} | {run.get('torch', '?')} |"
    out = []
    for model, t in (m.get("training") or {}).items():
        s = (t.get("timing") or {}).get("train_s")
        if s is not None and not t.get("reused"):
            out.append(f"| {label} | train {model} ({t.get('steps')} steps) | {s:.1f} | {tail}")
    for key, s in timing.items():
        if key.endswith("_s") and key != "total_s" and isinstance(s, (int, float)):
            out.append(f"| {label} | {key[:-2].replace('_', ' ')} | {s:.1f} | {tail}")
    if isinstance(timing.get("total_s"), (int, float)):
        out.append(f"| {label} | **total** | **{timing['total_s']:.1f}** | {tail}")
    return out


def table(dirs, totals_only: bool = False) -> list[str]:
    lines = ["| Run | Phase | Seconds | Date | Load avg (start -> end) | Threads | torch |",
             "|---|---|---|---|---|---|---|"]
    for d in map(Path, dirs):
        if not d.is_dir():
            raise ConfigError(f"{d} is not a run directory")
        files = sorted(d.rglob("metrics.json"), key=lambda f: f.stat().st_mtime)
        files = [f for f in files if "models" not in f.relative_to(d).parts]
        if not files:
            raise ConfigError(f"{d} holds no metrics.json (is it a run directory?)")
        for f in files:
            lines += [r for r in _rows(f, d) if not totals_only or "**total**" in r]
        summary = d / "summary.json"
        if summary.exists():
            wall = (json.loads(summary.read_text()).get("timing") or {}).get("wall_s")
            if wall is not None:
                lines.append(f"| `{d.name}` (main job) | **wall, everything** | **{wall:.1f}** | | | | |")
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description="the time table of runs, from their metrics.json")
    ap.add_argument("runs", nargs="+", help="run directories (a main job's folder, or single runs)")
    ap.add_argument("--out", type=Path, help="also write the table here")
    ap.add_argument("--totals", action="store_true", help="one row per run: its total (and a main job's wall time)")
    args = ap.parse_args(argv)
    text = "\n".join(table(args.runs, args.totals)) + "\n"
    sys.stdout.write(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    guard(main)
