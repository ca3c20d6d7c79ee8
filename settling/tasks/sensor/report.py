"""The sensor-fusion experiment's report: the critical separation, the onset and the branch against their
closed forms, and mean aggregation against settling at a few separations."""
from __future__ import annotations

import numpy as np

from settling.reporting.reporter import Reporter


def report(reporter: Reporter, m: dict, cfg) -> None:
    sc, sigma, op = cfg.sweep, cfg.task.sigma, cfg.operator
    c, b, e = m["critical"], m["branch_fit"], m["energy"]
    fmt = lambda v, s=".4f": "n/a" if v is None else format(v, s)  # noqa: E731
    reporter.section("Sensor fusion: critical separation (closed form vs measured)", [
        "| Quantity | Closed form | Measured |", "|---|---|---|",
        f"| Critical separation Delta_c | {c['closed_form']:.4f} (= 2 sigma sqrt(1 + 2 lam sigma^2)) | "
        f"{fmt(c['measured'])} (sweep bracket {c['coarse_bracket']}, zoomed {c['bracket']}) |",
        f"| Onset exponent (fit on {b['n_points']} refined points in {b['window']}) | 0.5 | {fmt(b['exponent'])} |",
        f"| Onset prefactor C in C sqrt(Delta - Delta_c) | {b['prefactor_closed_form']:.4f} | {fmt(b['prefactor'])} |",
        f"| max abs(settled amplitude - brentq branch) | 0 | {m['reference']['max_abs_error']:.2e} "
        f"(all points: {m['reference']['max_abs_error_all']:.2e}) |",
        f"| max abs(E(mean) - Delta^2 / 8 sigma^2) | 0 | {fmt(e['mean_closed_form_max_abs_error'], '.2e')} |",
        f"| max amplitude below Delta_c | 0 | {fmt(e['max_amplitude_below_critical'], '.2e')} |",
        "",
        f"sigma = {sigma}, dim = {cfg.task.dim}, lam_anchor = {op.lam_anchor}; {m['n']} separations in "
        f"[0, {sc.separation_max}], {op.steps} steps of lr {op.lr}; converged {m['converged']}/{m['n']}. "
        f"Above Delta_c the settled energy is below the mean's in {e['settled_below_mean_above_critical']}/"
        f"{e['n_above_critical']} runs; branches: {e['branches']}."])
    sw = m["sweep"]
    pick = np.unique(np.searchsorted(sw["separation"], np.array([0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0]) * sigma))
    lines = ["| Delta / sigma | E(mean) | E(settled) | abs(s* - mean) | brentq branch |", "|---|---|---|---|---|"]
    for i in pick[pick < len(sw["separation"])]:
        lines.append(f"| {sw['separation'][i] / sigma:.3f} | {sw['energy_mean'][i]:.4f} | {sw['energy_settled'][i]:.4f} | "
                     f"{sw['amplitude'][i]:.4f} | {sw['reference_amplitude'][i]:.4f} |")
    reporter.section("Sensor fusion: mean aggregation vs settling", lines)
