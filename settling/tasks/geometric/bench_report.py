"""The benchmark's report: the batched harness against the Python loop, settle()'s throughput and memory,
and the wall time and load the numbers were taken under."""
from __future__ import annotations

from settling.reporting import figures
from settling.reporting.reporter import Reporter


def _mib(v) -> str:
    return "n/a" if v is None else f"{v:.0f} MiB"


def report(reporter: Reporter, result: dict, b) -> None:
    bt = result["batched"]
    lines = ["| What | Value |", "|---|---|",
             f"| Table 2 + sweep, batched (best of {b.repeats}) | {bt['total_s']:.2f} s (median {bt['total_s_median']:.2f} s) |"]
    if "loop" in result:
        lp = result["loop"]
        flag = (f" ({lp['n_contexts']} contexts per point, measured {lp['measured_s']:.1f} s, extrapolated to "
                f"{lp['extrapolated_to']})") if lp["extrapolated"] else ""
        lines.append(f"| Table 2 + sweep, Python loop{flag} | {lp['total_s']:.1f} s |")
        lines.append(f"| Speed-up{' (against the extrapolated loop)' if lp['extrapolated'] else ''} | "
                     f"{result['speedup_table_plus_sweep']:.0f}x |")
    for t in result["throughput"]:
        lines.append(f"| settle, batch {t['batch']}, {t['dtype']}, {t['steps']} steps | {t['context_steps_per_s']:.3g} "
                     f"context-steps/s (median {t['context_steps_per_s_median']:.3g}); peak RSS {_mib(t['peak_rss_mib'])}, "
                     f"settle's own {_mib(t['settle_peak_over_inputs_mib'])} |")
    load = lambda v: "n/a" if v is None else ", ".join(f"{x:.2f}" for x in v)      # noqa: E731
    lines.append(f"| This benchmark's wall time | {result['wall_s']:.0f} s on {result['threads']} torch thread(s), "
                 f"{result['cpus']} CPUs; load average (1, 5, 15 min) {load(result['load_avg_start'])} at the start, "
                 f"{load(result['load_avg_end'])} at the end |")
    reporter.section("Benchmark", lines)
    reporter.figure("bench", figures.bench(result["throughput"]))


