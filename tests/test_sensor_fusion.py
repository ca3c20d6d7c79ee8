"""Illustration III: the evidence-mixture energy and the sensor-fusion pitchfork against closed forms.

The independent references: the mixture density itself (scipy.stats.norm), its bimodality counted on
a grid, central differences, and the onset law sqrt(3 sigma (Delta - 2 sigma)) derived by hand.
"""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.optimize import minimize_scalar
from scipy.stats import norm

from settling.errors import ConfigError
from settling.experiments.evaluator import evaluate
from settling.energies.base import EnergySum, ProposalAnchor
from settling.tasks.sensor.task import (
    EvidenceMixtureEnergy,
    branch_amplitude,
    critical_separation,
    mean_energy,
    sensor_contexts,
)

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("dim, lam", [(1, 0.0), (3, 0.0), (3, 0.4)])
def test_analytic_gradient_matches_central_differences_and_autograd(dim, lam, central_differences):
    ctx = sensor_contexts(np.linspace(0.5, 4.0, 6), 0.8, dim=dim, seed=3)
    # the anchor is the operator's lam_anchor term (anchored to the proposal), added to the evidence energy
    energy = EvidenceMixtureEnergy() if lam == 0 else EnergySum([EvidenceMixtureEnergy(), ProposalAnchor(lam)])
    ctx = ctx.with_anchor(ctx.mean() + 0.1)
    s = ctx.mean() + torch.as_tensor(np.random.default_rng(0).normal(0, 1.0, (6, dim)))
    e, g = energy.energy_and_grad(s, ctx)
    torch.testing.assert_close(e, energy(s, ctx), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(g, central_differences(lambda x: energy(x, ctx), s), rtol=1e-6, atol=1e-7)
    from settling.energies.base import Energy
    _, g_auto = Energy.energy_and_grad(energy, s, ctx)
    torch.testing.assert_close(g, g_auto, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("sigma", [0.5, 1.0, 1.7])
def test_energy_is_minus_log_mixture_density(sigma):
    ctx = sensor_contexts([1.3 * sigma] * 5, sigma, dim=1)
    s = torch.linspace(-3, 3, 5, dtype=torch.float64)[:, None] * sigma
    z1, z2 = float(ctx.z1[0, 0]), float(ctx.z2[0, 0])
    dens = 0.5 * norm.pdf(s[:, 0].numpy(), z1, sigma) + 0.5 * norm.pdf(s[:, 0].numpy(), z2, sigma)
    const = math.log(sigma * math.sqrt(2 * math.pi))           # the dropped normalising constant
    np.testing.assert_allclose(EvidenceMixtureEnergy()(s, ctx).numpy(), -np.log(dens) - const, rtol=1e-12)
    np.testing.assert_allclose(EvidenceMixtureEnergy()(ctx.mean(), ctx).numpy(), mean_energy(1.3 * sigma, sigma))


@pytest.mark.parametrize("sigma", [0.5, 1.0, 2.0])
def test_mixture_density_is_bimodal_exactly_above_two_sigma(sigma):
    x = np.linspace(-6 * sigma, 6 * sigma, 200001)
    for sep in np.array([1.8, 1.95, 2.05, 2.3]) * sigma:
        dens = 0.5 * norm.pdf(x, -sep / 2, sigma) + 0.5 * norm.pdf(x, sep / 2, sigma)
        maxima = int(((dens[1:-1] > dens[:-2]) & (dens[1:-1] > dens[2:])).sum())
        assert maxima == (2 if sep > critical_separation(sigma) else 1), (sep, maxima)
    assert critical_separation(sigma) == pytest.approx(2 * sigma)


@pytest.mark.parametrize("sigma, sep", [(1.0, 2.2), (1.0, 3.5), (0.6, 2.0)])
def test_brentq_branch_is_the_density_mode(sigma, sep):
    f = lambda x: -(0.5 * norm.pdf(x, -sep / 2, sigma) + 0.5 * norm.pdf(x, sep / 2, sigma))  # noqa: E731
    mode = minimize_scalar(f, bounds=(1e-9, sep), method="bounded", options={"xatol": 1e-12}).x
    assert branch_amplitude(sep, sigma) == pytest.approx(mode, abs=1e-6)
    assert branch_amplitude(1.9 * sigma, sigma) == 0.0


def run_cfg(compose_cfg, tmp_path, *overrides, figures=False):
    cfg = compose_cfg("eval", ["experiment=sensor_fusion", "sweep.separation_n=41", "sweep.refine_n=21",
                               "operator.steps=1000", "sweep.refine_steps=4000", f"figures.enabled={figures}",
                               "tensorboard=false", *overrides])
    return evaluate(cfg, tmp_path)


@pytest.mark.parametrize("overrides, sigma, kappa", [
    (("operator.lr=1.5",), 1.0, 1.0),
    (("task.sigma=0.5", "operator.lr=0.375", "sweep.separation_max=2.0"), 0.5, 1.0),
    (("task.dim=3", "operator.lam_anchor=0.3", "task.centre=0.7", "operator.lr=0.93"), 1.0, 1.6),
], ids=["sigma1", "sigma0.5", "dim3_anchor"])
def test_pitchfork_at_two_sigma_with_square_root_onset(compose_cfg, tmp_path, overrides, sigma, kappa):
    m = run_cfg(compose_cfg, tmp_path, *overrides)
    dc = 2 * sigma * math.sqrt(kappa)                         # closed form, written out here
    assert abs(m["critical"]["measured"] - dc) < 1e-3 * sigma
    lo, hi = m["critical"]["coarse_bracket"]                 # (the zoomed one may sit a hair above: slowing)
    assert lo <= dc <= hi
    sep, amp = np.asarray(m["sweep"]["separation"]), np.asarray(m["sweep"]["amplitude"])
    assert amp[sep < dc - 0.05 * sigma].max() < 1e-8          # the mean is the consensus below Delta_c
    assert abs(m["branch_fit"]["exponent"] - 0.5) < 0.02
    c = math.sqrt(3 * sigma * kappa ** -1.5)                  # |x| ~ c sqrt(Delta - Delta_c)
    assert m["branch_fit"]["prefactor"] == pytest.approx(c, rel=0.05)
    # Away from Delta_c the settled state is the stationary point given by brentq.
    assert m["reference"]["max_abs_error"] < 1e-8
    # Above Delta_c the mean is a local maximum along z1 -> z2: settling leaves it and lowers the energy.
    e_mean, e_set = np.asarray(m["sweep"]["energy_mean"]), np.asarray(m["sweep"]["energy_settled"])
    above = sep > dc + 0.05 * sigma
    assert (e_set[above] < e_mean[above] - 1e-6).all()
    assert (amp[above] > 0.3 * sigma).all()
    assert m["converged"] == m["n"]


def test_tie_break_alone_selects_the_branch(compose_cfg, tmp_path):
    """Without the one-time tie-break the mean is an exact fixed point even above Delta_c."""
    m = run_cfg(compose_cfg, tmp_path, "operator.sigma=0", "sweep.refine_n=4")
    assert max(m["sweep"]["amplitude"]) == 0.0
    assert m["critical"]["measured"] is None


def test_outputs_and_determinism(compose_cfg, tmp_path):
    fast = ("operator.lr=1.5", "sweep.refine_steps=1000", "figures.figure_steps=30")
    a = run_cfg(compose_cfg, tmp_path / "a", *fast, figures=True)
    b = run_cfg(compose_cfg, tmp_path / "b", *fast)
    for key in ("critical", "branch_fit", "sweep", "refinement", "energy"):
        assert a[key] == b[key]
    saved = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert saved["critical"]["closed_form"] == 2.0
    assert (tmp_path / "a" / "table.md").read_text().count("Sensor fusion") == 2
    assert (tmp_path / "a" / "figures" / "sensor_fusion.png").stat().st_size > 10_000
    assert (tmp_path / "a" / "figures" / "sensor_fusion.pdf").exists()


@pytest.mark.parametrize("override, key", [("task.sigma=-1", "task.sigma"), ("operator.lr=2.5", "operator.lr"),
                                           ("sweep.separation_n=2", "sweep.separation_n")])
def test_bad_sensor_values_name_the_key(compose_cfg, tmp_path, override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        run_cfg(compose_cfg, tmp_path, override)


def test_cli_reports_a_bad_sensor_value_in_one_line(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "eval" / "evaluate.py"), "experiment=sensor_fusion",
                        "task.sigma=-1", f"hydra.run.dir={tmp_path}"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert r.returncode != 0 and len(lines) == 1 and "task.sigma must be > 0, got -1" in lines[0], r.stderr
