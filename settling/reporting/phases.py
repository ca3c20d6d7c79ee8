"""The report of the phases every task shares (``settling.experiments.phases``)."""
from __future__ import annotations


def alignment_lines(a: dict) -> list[str]:
    """The lemma on the descended energy, and the cosine of the learned terms against the analytic ones."""
    lem = a["lemma"]
    q = lambda d: "n/a" if d["median"] is None else f"{d['median']:.3g} [p90 {d['p90']:.3g}, max {d['max']:.3g}]"  # noqa: E731
    lines = [f"{a['paths']} paths x {a['steps']} steps (every {lem['every']}th step checked, {lem['steps']} steps); "
             f"eta L: {q(lem['eta_L'])}; stable (max eta L < 2): {lem['stable']}; the conditions held on "
             f"{lem['conditions_held']} steps, which decreased by the promised amount on "
             f"{lem['guaranteed_decrease_when_held']}; the energy decreased on {lem['decreased']:.3f} of all steps" +
             ("" if lem.get("clip_active") is None else f"; the gradient clip was active on {lem['clip_active']:.3f} of them") +
             ".", "",
             "| Gradients compared | Region | States | cosine (median [p10, p90]) |", "|---|---|---|---|"]
    for pair, regions in a["by_term"].items():
        for region, b in regions.items():
            c = b["cosine"]
            cos = "n/a" if c["median"] is None else f"{c['median']:.3f} [{c['p10']:.3f}, {c['p90']:.3f}]"
            lines.append(f"| {pair} | {region} | {b['states']} | {cos} |")
    return lines
