"""Illustration III, made quantitative: the pitchfork of two-sensor fusion in the separation.

``SensorFusion`` is the experiment behind ``python eval/evaluate.py experiment=sensor_fusion``. The sweep
runs Settling through the one harness on the sensor task (``settling.tasks.sensor``): for each separation
Delta, mean aggregation answers m = (z1 + z2) / 2, and Settling starts there, adds a one-time seeded
tie-break and relaxes the evidence-mixture energy. Measured against the closed forms: E(m) = Delta^2 /
8 sigma^2, the critical separation 2 sigma sqrt(1 + 2 lam sigma^2), the brentq branch, the square-root onset.
"""
from __future__ import annotations

from settling.reporting.notes import Note, run_notes
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from scipy.optimize import curve_fit

from settling.energies.base import EnergySum, ProposalAnchor
from settling.errors import require
from settling.experiments.evaluator import Experiment
from settling.harness import ExperimentConfig, run_methods
from settling.methods.settling import Settling
from settling.tasks.sensor import report as sensor_report
from settling.reporting.reporter import FiguresConfig, Reporter
from settling.tasks.sensor import plots as sensor_plots
from settling.tasks.sensor.task import (
    SensorConfig,
    SensorTask,
    branch_amplitude,
    branch_axis,
    branch_prefactor,
    critical_separation,
    mean_energy,
)


@dataclass
class SensorSweep:
    """The separations swept, and the refinement that fits the onset."""

    separation_max: float = 4.0      # Delta over linspace(0, separation_max, separation_n)
    separation_n: int = 161   # separations in the coarse sweep
    amplitude_threshold: float = 1e-2  # |s* - mean| above this counts as a selected branch
    refine_n: int = 41               # the onset fit sweep: linspace(lo, lo + refine_span sigma) above the zoomed bracket
    refine_span: float = 0.02        # in units of sigma; the onset is fitted only this close to Delta_c
    refine_steps: int = 20000        # descent slows critically near Delta_c (rate ~ lr |Delta - Delta_c|)

    def __post_init__(self):
        require(self.separation_max > 0, "separation_max", "> 0", self.separation_max)
        require(self.separation_n >= 3, "separation_n", ">= 3", self.separation_n)
        require(self.amplitude_threshold > 0, "amplitude_threshold", "> 0", self.amplitude_threshold)
        require(self.refine_n >= 4, "refine_n", ">= 4 (a 3-parameter fit)", self.refine_n)
        require(self.refine_span > 0, "refine_span", "> 0", self.refine_span)
        require(self.refine_steps >= 1, "refine_steps", ">= 1", self.refine_steps)


@dataclass
class SensorFigures(FiguresConfig):
    figure_separation: float = 3.0   # the separation of the energy-field and trajectory panels
    figure_steps: int = 60           # the steps of the recorded trajectory

    def __post_init__(self):
        super().__post_init__()
        require(self.figure_separation > 0, "figure_separation", "> 0", self.figure_separation)
        require(self.figure_steps >= 1, "figure_steps", ">= 1", self.figure_steps)


@dataclass
class SensorFusionConfig(ExperimentConfig):
    task: SensorConfig = field(default_factory=SensorConfig)
    sweep: SensorSweep = field(default_factory=SensorSweep)
    figures: SensorFigures = field(default_factory=SensorFigures)

    def __post_init__(self):
        super().__post_init__()
        op, sigma = self.operator, self.task.sigma
        lr_max = 2.0 * sigma ** 2 / (1.0 + 2.0 * op.lam_anchor * sigma ** 2)
        require(op.lr < lr_max, "operator.lr", f"< 2 sigma^2 / (1 + 2 lam_anchor sigma^2) = {lr_max:.4g} (the "
                "descent's stability bound)", op.lr)
        require(op.tie_break == "seeded" and op.anchor_to == "proposal", "operator.tie_break",
                "'seeded', with anchor_to 'proposal' (the closed forms anchor to the mean)", op.tie_break)

# Measured at the defaults (sigma = 1, 161 separations, 3000 steps of lr 1, tie-break std 1e-3, seed 0).
SENSOR_DEFAULTS = {"task.sigma": 1.0, "task.seed": 0, "sweep.separation_n": 161, "sweep.separation_max": 4.0,
                   "operator.steps": 3000, "operator.lr": 1.0, "operator.sigma": 1e-3, "operator.tol": 1e-8}
NOTES = {
    "brentq_agreement": Note((
        "reference.max_abs_error (6.4e-15) leaves out the sweep points within one grid step (0.025) of Delta_c; "
        "over all 161 points the largest error is reference.max_abs_error_all = 9.6e-4. It comes from one point, "
        "Delta = Delta_c = 2 sigma exactly (Delta_c -/+ one step agree to 1.1e-15). There the mean is the only "
        "stationary point (brentq gives 0) but it is degenerate: E = x^4 / (12 sigma^4) + O(x^6), so descent "
        "from the tie-break x0 creeps as x0 / sqrt(1 + 2 lr x0^2 t / (3 sigma^4)). With that point's x0 = "
        "9.6428e-4 this predicts 9.63383708e-4 after 3000 steps; the measured amplitude is 9.63383708e-4. Its "
        "gradient norm, x^3 / (3 sigma^4) = 3.0e-10, is below operator.tol = 1e-8, so the run counts as converged "
        "while it is still 9.6e-4 from the mean (more steps do not close this: reaching 1e-14 would take about "
        "1e28). The same holds in the refinement window: branch_fit.fine_max_abs_error (1.3e-4) is its "
        "Delta = Delta_c point, still at its tie-break 1.257e-4 after 20,000 steps, and that point is inside the "
        "onset fit."), SENSOR_DEFAULTS),
}




def settle_sensors(cfg, separations, *, steps: int, record: bool = False) -> dict:
    """Mean aggregate + one-time tie-break, then Settling on the evidence mixture (+ the anchor), through the
    harness: the task's per-context metrics and the run's stats."""
    task = SensorTask(cfg.task, dtype=cfg.torch_dtype, device=cfg.device)
    method = Settling(task.space, task.mean_proposal(), task.analytic_energy(), replace(cfg.operator, steps=steps),
                      record=record)
    ctx = task.contexts(separations)
    _, raw = run_methods(task, {"settling": method}, ctx)
    return {"ctx": ctx, "task": task, **raw["settling"]}


def total_energy(cfg, task):
    """The energy Settling descends: the evidence mixture, plus lam_anchor |s - mean|^2."""
    lam = cfg.operator.lam_anchor
    return task.analytic_energy() if lam == 0 else EnergySum([task.analytic_energy(), ProposalAnchor(lam)])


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
    r = settle_sensors(cfg, sep, steps=steps)
    stats = r["info"]["stats"]
    amp, offset = r["amplitude"].cpu().numpy(), r["signed_offset"].cpu().numpy()
    return {"separation": sep, "amplitude": amp, "signed_offset": offset,
            "branch": np.where(amp > cfg.sweep.amplitude_threshold, np.sign(offset), 0.0),
            "energy_mean": r["energy_mean"].cpu().numpy(),
            "energy_settled": stats.energy[:, -1].cpu().numpy(),
            "final_grad_norm": stats.final_grad_norm.cpu().numpy(),
            "converged": stats.converged.cpu().numpy(), "diverged": stats.diverged.cpu().numpy(),
            "reference_amplitude": np.array([branch_amplitude(d, cfg.task.sigma, cfg.operator.lam_anchor) for d in sep])}


def zoom_bracket(cfg, br):
    """Shrink the bracket tenfold per round (11-point sweeps) until it is below refine_span sigma / 4."""
    sc = cfg.sweep
    while br[1] - br[0] > 0.25 * sc.refine_span * cfg.task.sigma:
        sep = np.linspace(br[0], br[1], 11)
        inner = bracket(sep, sweep(cfg, sep, sc.refine_steps)["amplitude"], sc.amplitude_threshold)
        if inner is None:         # the coarse bracket's upper point did not repeat: keep what we have
            break
        br = inner
    return br


def run_sweep(cfg) -> dict:
    """The coarse sweep over [0, separation_max], then a refinement sweep just above its bracket."""
    sc, sigma, lam = cfg.sweep, cfg.task.sigma, cfg.operator.lam_anchor
    coarse = sweep(cfg, np.linspace(0.0, sc.separation_max, sc.separation_n), cfg.operator.steps)
    sep, amp, e_mean, e_settled = (coarse[k] for k in ("separation", "amplitude", "energy_mean", "energy_settled"))
    dc = critical_separation(sigma, lam)
    step = float(sep[1] - sep[0])
    far = np.abs(sep - dc) > step                                              # one grid step away from Delta_c
    below, above = sep < dc - step, sep > dc + step
    br = bracket(sep, amp, sc.amplitude_threshold)
    fit, fine = {"measured": None, "prefactor": None, "exponent": None}, None
    if br is not None:
        br = zoom_bracket(cfg, br)
        fine = sweep(cfg, np.linspace(br[0], br[0] + sc.refine_span * sigma, sc.refine_n), sc.refine_steps)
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
                       "prefactor_closed_form": branch_prefactor(sigma, lam),
                       "window": None if fine is None else [float(fine["separation"][0]), float(fine["separation"][-1])],
                       "n_points": None if fine is None else int((fine["converged"] & ~fine["diverged"]).sum()),
                       "fine_max_abs_error": None if fine is None else
                       float(np.abs(fine["amplitude"] - fine["reference_amplitude"])[fine["converged"]].max())},
        "reference": {"max_abs_error": float(np.abs(amp - coarse["reference_amplitude"])[far].max()),
                      "max_abs_error_all": float(np.abs(amp - coarse["reference_amplitude"]).max()),
                      "note": "|s* - mean| against brentq on the stationarity equation; 'max_abs_error' leaves out "
                              "the sweep points within one grid step of Delta_c, where descent slows critically"},
        "energy": {"mean_closed_form_max_abs_error": float(np.abs(e_mean - mean_energy(sep, sigma)).max())
                   if lam == 0 else None,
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
    f, sigma = cfg.figures, cfg.task.sigma
    r = settle_sensors(cfg, [f.figure_separation], steps=f.figure_steps, record=True)
    ctx, stats = r["ctx"], r["info"]["stats"]
    energy = total_energy(cfg, r["task"])
    mean, u = ctx.mean(), branch_axis(ctx)                                     # (1, D)
    half = 0.5 * f.figure_separation
    x = torch.linspace(-half - 2.5 * sigma, half + 2.5 * sigma, 401, dtype=mean.dtype, device=mean.device)
    grid = mean + x[:, None] * u                                               # (X, D) points on the axis
    rep = ctx[[0] * len(x)]
    field = energy(grid, rep.with_anchor(rep.mean()))                         # (X,)
    traj = ((stats.trajectory[:, 0] - mean) * u).sum(1)                        # (K+1,) offset along the axis
    return {"separation": f.figure_separation, "x": x.cpu().tolist(), "energy_field": field.cpu().tolist(),
            "z_offsets": [-half, half], "trajectory": traj.cpu().tolist(),
            "trajectory_energy": stats.energy[0].cpu().tolist(),
            "energy_mean": float(energy(mean, ctx.with_anchor(mean))[0]), "energy_settled": float(stats.energy[0, -1]),
            "settled_offset": float(traj[-1])}


def energy_map(cfg, sep: np.ndarray) -> dict:
    """E(mean + x u) - min over x, for each separation: the background of the bifurcation diagram."""
    sigma = cfg.task.sigma
    x = np.linspace(-0.5 * cfg.sweep.separation_max - sigma, 0.5 * cfg.sweep.separation_max + sigma, 241)
    task = SensorTask(cfg.task)
    ctx = task.contexts(np.repeat(sep, len(x)))
    pts = ctx.mean() + torch.as_tensor(np.tile(x, len(sep)))[:, None] * branch_axis(ctx)
    e = total_energy(cfg, task)(pts, ctx.with_anchor(ctx.mean())).reshape(len(sep), len(x)).numpy()
    return {"x": x, "separation": sep, "energy": e - e.min(1, keepdims=True)}


class SensorFusion(Experiment):
    """The separation sweep against the closed forms, its onset fit, and the figure."""

    name = "sensor_fusion"
    Config = SensorFusionConfig

    def own(self) -> dict:
        with self.timed("sweep_s"):
            return {**run_sweep(self.cfg), "notes": run_notes(self.cfg, NOTES)}

    def report(self, rep: Reporter) -> None:
        cfg, c = self.cfg, self.metrics["critical"]
        sensor_report.report(rep, self.metrics, cfg)
        rep.hparams({"sensor/sigma": cfg.task.sigma, "sensor/dim": cfg.task.dim, "operator/lr": cfg.operator.lr},
                    {"hparam/critical_abs_error": c["abs_error"] if c["abs_error"] is not None else float("nan")})

    def figures(self, rep: Reporter) -> None:
        m, cfg = self.metrics, self.cfg
        m["figure_run"] = figure_run(cfg)
        background = energy_map(cfg, np.asarray(m["sweep"]["separation"]))
        rep.figure("sensor_fusion", sensor_plots.sensor_fusion(m["figure_run"], m, background, cfg.task.sigma))

    def headline(self):
        c = self.metrics["critical"]
        return None if c.get("measured") is None else \
            f"critical separation {c['measured']:.5f} (closed form {c.get('closed_form')})"
