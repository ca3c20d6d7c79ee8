"""Illustration III, made quantitative: the pitchfork of two-sensor fusion in the separation.

``run(cfg, out_dir)`` is the runner behind ``python eval/evaluate.py experiment=sensor_fusion``.
For each separation Delta of the sweep, mean aggregation answers m = (z1 + z2) / 2 and Settling
starts there, adds a one-time seeded tie-break, and runs ``settle`` on the evidence-mixture energy
(``settling.tasks.sensor``). Measured against the closed forms: E(m) = Delta^2 / 8 sigma^2, the
critical separation 2 sigma sqrt(1 + 2 lam sigma^2), the brentq branch, the square-root onset.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import curve_fit

from settling import plots_domains
from settling.errors import require
from settling.harness import torch_dtype
from settling.methods.settling import seeded_tie_break
from settling.operator import settle
from settling.reporting import Reporter
from settling.tasks.sensor import (
    EvidenceMixtureEnergy,
    branch_amplitude,
    branch_prefactor,
    critical_separation,
    mean_energy,
    sensor_contexts,
)

# The config blocks this experiment reads: metrics.json records these (and the common keys) only.
CONFIG_BLOCKS = ("sensor", "figures")

# Measured at the defaults (sigma = 1, 161 separations, 3000 steps of lr 1, tie-break std 1e-3, seed 0).
NOTES = {
    "brentq_agreement": (
        "reference.max_abs_error (6.4e-15) leaves out the sweep points within one grid step (0.025) of Delta_c; "
        "over all 161 points the largest error is reference.max_abs_error_all = 9.6e-4. It comes from one point, "
        "Delta = Delta_c = 2 sigma exactly (Delta_c -/+ one step agree to 1.1e-15). There the mean is the only "
        "stationary point (brentq gives 0) but it is degenerate: E = x^4 / (12 sigma^4) + O(x^6), so descent "
        "from the tie-break x0 creeps as x0 / sqrt(1 + 2 lr x0^2 t / (3 sigma^4)). With that point's x0 = "
        "9.6428e-4 this predicts 9.63383708e-4 after 3000 steps; the measured amplitude is 9.63383708e-4. Its "
        "gradient norm, x^3 / (3 sigma^4) = 3.0e-10, is below sensor.tol = 1e-8, so the run counts as converged "
        "while it is still 9.6e-4 from the mean (more steps do not close this: reaching 1e-14 would take about "
        "1e28). The same holds in the refinement window: branch_fit.fine_max_abs_error (1.3e-4) is its "
        "Delta = Delta_c point, still at its tie-break 1.257e-4 after 20,000 steps, and that point is inside the "
        "onset fit."),
}


def validate_sensor_config(sc) -> None:
    """Value checks of ``cfg.sensor``; each error names its key."""
    def need(ok, key, rule):
        require(ok, f"sensor.{key}", rule, getattr(sc, key))

    need(sc.sigma > 0, "sigma", "> 0")
    need(sc.dim >= 1, "dim", ">= 1")
    need(sc.separation_max > 0, "separation_max", "> 0")
    need(sc.separation_n >= 3, "separation_n", ">= 3")
    need(sc.lam_anchor >= 0, "lam_anchor", ">= 0")
    need(sc.steps >= 1, "steps", ">= 1")
    need(sc.lr > 0, "lr", "> 0")
    lr_max = 2.0 * sc.sigma ** 2 / (1.0 + 2.0 * sc.lam_anchor * sc.sigma ** 2)
    need(sc.lr < lr_max, "lr", f"< 2 sigma^2 / (1 + 2 lam_anchor sigma^2) = {lr_max:.4g} (the descent's stability bound)")
    need(sc.tie_break >= 0, "tie_break", ">= 0")
    need(sc.tol >= 0, "tol", ">= 0")
    need(sc.amplitude_threshold > 0, "amplitude_threshold", "> 0")
    need(sc.refine_n >= 4, "refine_n", ">= 4 (a 3-parameter fit)")
    need(sc.refine_span > 0, "refine_span", "> 0")
    need(sc.refine_steps >= 1, "refine_steps", ">= 1")
    need(sc.figure_separation > 0, "figure_separation", "> 0")
    need(sc.figure_steps >= 1, "figure_steps", ">= 1")


def settle_sensors(ctx, sc, *, steps=None, record=False):
    """Mean aggregate + one-time tie-break, then ``settle`` on the evidence mixture (+ anchor)."""
    mean = ctx.mean()                                                          # (B, D)
    eps = seeded_tie_break(ctx.seeds.tolist(), sc.tie_break, torch.ones(mean.shape[1], dtype=torch.bool),
                           offset=0, dtype=mean.dtype, device=mean.device)     # (B, D)
    energy = EvidenceMixtureEnergy(sc.lam_anchor)
    state, stats = settle(mean, ctx.with_anchor(mean), energy, steps=sc.steps if steps is None else steps,
                          lr=sc.lr, tie_break=eps, tol=sc.tol, record=record)
    return state, stats, energy


def branch_axis(ctx) -> torch.Tensor:
    """(B, D) unit vector from z1 to z2 (the first axis where they coincide)."""
    d = ctx.z2 - ctx.z1
    n = torch.linalg.vector_norm(d, dim=1, keepdim=True)
    first = torch.zeros_like(d)
    first[:, 0] = 1.0
    return torch.where(n > 0, d / n.clamp_min(1e-300), first)


def bracket(sep: np.ndarray, amp: np.ndarray, threshold: float):
    """(lo, hi): the last separation at or below ``threshold`` before the first one above it."""
    above = np.flatnonzero(amp > threshold)
    if len(above) == 0 or above[0] == 0:
        return None
    return float(sep[above[0] - 1]), float(sep[above[0]])


def fit_onset(sep: np.ndarray, amp: np.ndarray) -> dict:
    """A = C (Delta - Delta_c)^gamma, all three fitted (the exponent is measured, not assumed)."""
    def model(d, dc, c, g):
        return c * np.clip(d - dc, 0.0, None) ** g

    (dc, c, g), _ = curve_fit(model, sep, amp, p0=(sep[0], 1.0, 0.5),
                              bounds=([sep[0] - (sep[-1] - sep[0]), 1e-6, 0.05], [sep[-1], 1e3, 2.0]),
                              xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=50000)
    return {"measured": float(dc), "prefactor": float(c), "exponent": float(g)}


def sweep(cfg, sep: np.ndarray, steps: int) -> dict:
    """Settle one context per separation; amplitudes, branches and energies as numpy arrays."""
    sc = cfg.sensor
    ctx = sensor_contexts(sep, sc.sigma, dim=sc.dim, centre=sc.centre, seed=sc.seed,
                          dtype=torch_dtype(cfg.dtype), device=cfg.device)
    state, stats, energy = settle_sensors(ctx, sc, steps=steps)
    mean = ctx.mean()
    offset = ((state - mean) * branch_axis(ctx)).sum(1).cpu().numpy()         # (S,) signed, toward z2
    amp = torch.linalg.vector_norm(state - mean, dim=1).cpu().numpy()         # (S,)
    return {"separation": sep, "amplitude": amp, "signed_offset": offset,
            "branch": np.where(amp > sc.amplitude_threshold, np.sign(offset), 0.0),
            "energy_mean": energy(mean, ctx.with_anchor(mean)).cpu().numpy(),
            "energy_settled": stats.energy[:, -1].cpu().numpy(),
            "final_grad_norm": stats.final_grad_norm.cpu().numpy(),
            "converged": stats.converged.cpu().numpy(), "diverged": stats.diverged.cpu().numpy(),
            "reference_amplitude": np.array([branch_amplitude(d, sc.sigma, sc.lam_anchor) for d in sep])}


def zoom_bracket(cfg, br):
    """Shrink the bracket tenfold per round (11-point sweeps) until it is below refine_span sigma / 4."""
    sc = cfg.sensor
    while br[1] - br[0] > 0.25 * sc.refine_span * sc.sigma:
        sep = np.linspace(br[0], br[1], 11)
        inner = bracket(sep, sweep(cfg, sep, sc.refine_steps)["amplitude"], sc.amplitude_threshold)
        if inner is None:         # the coarse bracket's upper point did not repeat: keep what we have
            break
        br = inner
    return br


def run_sweep(cfg) -> dict:
    """The coarse sweep over [0, separation_max], then a refinement sweep just above its bracket."""
    sc = cfg.sensor
    coarse = sweep(cfg, np.linspace(0.0, sc.separation_max, sc.separation_n), sc.steps)
    sep, amp, e_mean, e_settled = (coarse[k] for k in ("separation", "amplitude", "energy_mean", "energy_settled"))
    dc = critical_separation(sc.sigma, sc.lam_anchor)
    step = float(sep[1] - sep[0])
    far = np.abs(sep - dc) > step                                              # one grid step away from Delta_c
    below, above = sep < dc - step, sep > dc + step
    br = bracket(sep, amp, sc.amplitude_threshold)
    fit, fine = {"measured": None, "prefactor": None, "exponent": None}, None
    if br is not None:
        br = zoom_bracket(cfg, br)
        fine = sweep(cfg, np.linspace(br[0], br[0] + sc.refine_span * sc.sigma, sc.refine_n), sc.refine_steps)
        use = fine["converged"] & ~fine["diverged"]       # a point still creeping off the mean would bias the fit
        if use.sum() >= 4:
            fit = fit_onset(fine["separation"][use], fine["amplitude"][use])
    listed = lambda d: {k: v.tolist() for k, v in d.items()}  # noqa: E731
    return {
        "critical": {"closed_form": dc, "measured": fit["measured"], "bracket": None if br is None else list(br),
                     "coarse_bracket": bracket(sep, amp, sc.amplitude_threshold),
                     "abs_error": None if fit["measured"] is None else abs(fit["measured"] - dc),
                     "grid_step": step},
        "branch_fit": {"exponent": fit["exponent"], "exponent_closed_form": 0.5, "prefactor": fit["prefactor"],
                       "prefactor_closed_form": branch_prefactor(sc.sigma, sc.lam_anchor),
                       "window": None if fine is None else [float(fine["separation"][0]), float(fine["separation"][-1])],
                       "n_points": None if fine is None else int((fine["converged"] & ~fine["diverged"]).sum()),
                       "fine_max_abs_error": None if fine is None else
                       float(np.abs(fine["amplitude"] - fine["reference_amplitude"])[fine["converged"]].max())},
        "reference": {"max_abs_error": float(np.abs(amp - coarse["reference_amplitude"])[far].max()),
                      "max_abs_error_all": float(np.abs(amp - coarse["reference_amplitude"]).max()),
                      "note": "|s* - mean| against brentq on the stationarity equation; 'max_abs_error' leaves out "
                              "the sweep points within one grid step of Delta_c, where descent slows critically"},
        "energy": {"mean_closed_form_max_abs_error": float(np.abs(e_mean - mean_energy(sep, sc.sigma)).max())
                   if sc.lam_anchor == 0 else None,
                   "max_amplitude_below_critical": float(amp[below].max()) if below.any() else None,
                   "settled_below_mean_above_critical": int((e_settled[above] < e_mean[above]).sum()),
                   "n_above_critical": int(above.sum()),
                   "branches": {"toward_z1": int((coarse["branch"] < 0).sum()),
                                "toward_z2": int((coarse["branch"] > 0).sum()),
                                "mean": int((coarse["branch"] == 0).sum())}},
        "converged": int(coarse["converged"].sum()), "diverged": int(coarse["diverged"].sum()), "n": len(sep),
        "sweep": listed(coarse), "refinement": None if fine is None else listed(fine),
    }


def figure_run(cfg) -> dict:
    """One context at ``figure_separation``: the energy field along z1 -> z2 and the recorded trajectory."""
    sc = cfg.sensor
    ctx = sensor_contexts([sc.figure_separation], sc.sigma, dim=sc.dim, centre=sc.centre, seed=sc.seed,
                          dtype=torch_dtype(cfg.dtype), device=cfg.device)
    state, stats, energy = settle_sensors(ctx, sc, steps=sc.figure_steps, record=True)
    mean, u = ctx.mean(), branch_axis(ctx)                                     # (1, D)
    half = 0.5 * sc.figure_separation
    x = torch.linspace(-half - 2.5 * sc.sigma, half + 2.5 * sc.sigma, 401, dtype=mean.dtype, device=mean.device)
    grid = mean + x[:, None] * u                                               # (X, D) points on the axis
    rep = ctx[[0] * len(x)]
    field = energy(grid, rep.with_anchor(rep.mean()))                         # (X,)
    traj = ((stats.trajectory[:, 0] - mean) * u).sum(1)                        # (K+1,) offset along the axis
    return {"separation": sc.figure_separation, "x": x.cpu().tolist(), "energy_field": field.cpu().tolist(),
            "z_offsets": [-half, half], "trajectory": traj.cpu().tolist(),
            "trajectory_energy": stats.energy[0].cpu().tolist(),
            "energy_mean": float(energy(mean, ctx.with_anchor(mean))[0]), "energy_settled": float(stats.energy[0, -1]),
            "settled_offset": float(traj[-1])}


def energy_map(cfg, sep: np.ndarray) -> dict:
    """E(mean + x u) - min over x, for each separation: the background of the bifurcation diagram."""
    sc = cfg.sensor
    x = np.linspace(-0.5 * sc.separation_max - sc.sigma, 0.5 * sc.separation_max + sc.sigma, 241)
    seps = np.repeat(sep, len(x))
    ctx = sensor_contexts(seps, sc.sigma, dim=sc.dim, centre=sc.centre, seed=sc.seed, dtype=torch.float64)
    u = branch_axis(ctx)
    pts = ctx.mean() + torch.as_tensor(np.tile(x, len(sep)))[:, None] * u
    e = EvidenceMixtureEnergy(sc.lam_anchor)(pts, ctx.with_anchor(ctx.mean())).reshape(len(sep), len(x)).numpy()
    return {"x": x, "separation": sep, "energy": e - e.min(1, keepdims=True)}


def report(reporter: Reporter, m: dict, sc) -> None:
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
        f"sigma = {sc.sigma}, dim = {sc.dim}, lam_anchor = {sc.lam_anchor}; {m['n']} separations in "
        f"[0, {sc.separation_max}], {sc.steps} steps of lr {sc.lr}; converged {m['converged']}/{m['n']}. "
        f"Above Delta_c the settled energy is below the mean's in {e['settled_below_mean_above_critical']}/"
        f"{e['n_above_critical']} runs; branches: {e['branches']}."])
    sw = m["sweep"]
    pick = np.unique(np.searchsorted(sw["separation"], np.array([0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0]) * sc.sigma))
    lines = ["| Delta / sigma | E(mean) | E(settled) | abs(s* - mean) | brentq branch |", "|---|---|---|---|---|"]
    for i in pick[pick < len(sw["separation"])]:
        lines.append(f"| {sw['separation'][i] / sc.sigma:.3f} | {sw['energy_mean'][i]:.4f} | {sw['energy_settled'][i]:.4f} | "
                     f"{sw['amplitude'][i]:.4f} | {sw['reference_amplitude'][i]:.4f} |")
    reporter.section("Sensor fusion: mean aggregation vs settling", lines)


def run(cfg, out_dir: Path) -> dict:
    sc = cfg.sensor
    validate_sensor_config(sc)
    timing = {}
    t0 = time.perf_counter()
    metrics = {"experiment": "sensor_fusion", **run_sweep(cfg), "timing": timing, "notes": NOTES}
    timing["sweep_s"] = time.perf_counter() - t0

    reporter = Reporter(out_dir, cfg)
    report(reporter, metrics, sc)
    sw = metrics["sweep"]
    for i, d in enumerate(sw["separation"]):
        reporter.scalars("sensor", {"sweep": {"amplitude": sw["amplitude"][i], "reference": sw["reference_amplitude"][i],
                                              "energy_mean": sw["energy_mean"][i],
                                              "energy_settled": sw["energy_settled"][i]}}, step=i)
    if cfg.figures.enabled:
        t0 = time.perf_counter()
        metrics["figure_run"] = figure_run(cfg)
        background = energy_map(cfg, np.asarray(sw["separation"]))
        reporter.figure("sensor_fusion", plots_domains.sensor_fusion(metrics["figure_run"], metrics, background, sc.sigma))
        timing["figures_s"] = time.perf_counter() - t0
    c = metrics["critical"]
    reporter.hparams({"sensor/" + k: v for k, v in sc.items()},
                     {"hparam/critical_abs_error": c["abs_error"] if c["abs_error"] is not None else float("nan")})
    reporter.close()
    if c.get("measured") is not None:
        metrics["headline"] = f"critical separation {c['measured']:.5f} (closed form {c.get('closed_form')})"
    return metrics
